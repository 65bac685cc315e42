"""Ground truth of benchmark captures: the ``gt/`` folder of DESIGN.md, read and written.

```
gt/scene_gt.json            {"format": "fire3d-gt", "version": 1, "objects": [...], ...}
gt/instances/000000.png     uint16 per frame: 0 = no label, 1 = background, k + 2 = object k
gt/meshes/<id>.ply          object mesh in world coordinates (complete, unseen sides included)
```

Extra keys written by the synthetic generator (readers that do not know them ignore them):
per object ``material``, ``support`` (``floor`` or an object id), ``support_z``, ``source``
(``procedural`` or the real mesh it came from), ``watertight``, ``frames_visible`` (frames
showing at least 10 of its pixels);
top level ``background`` (its mesh and instance value), ``cameras`` (the exact camera-to-world
pose per frame; on the noisy tier capture.json holds perturbed ones), ``tier``, ``seed``, ``room``.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh

from backend.errors import Fire3DError
from backend.geometry import OBB

GT_FORMAT = "fire3d-gt"
GT_VERSION = 1


@dataclass
class GTObject:
    """One ground-truth object."""

    id: str
    instance_value: int
    """Its value in the instance images (k + 2 for object k)."""
    category: str
    obb: OBB
    """Gravity-aligned box in the DESIGN.md object frame (+X along the longer side)."""
    mesh_path: Path
    """Absolute path of its world-space mesh."""
    extra: dict = field(default_factory=dict)
    """Other keys of its scene_gt.json entry (material, support, ...)."""

    def load_mesh(self) -> trimesh.Trimesh:
        """The complete object mesh in world coordinates."""
        if not self.mesh_path.is_file():
            raise Fire3DError(f"{self.mesh_path} is missing: the ground truth of this capture is incomplete; "
                              "regenerate it with python -m backend.eval.synth.")
        return trimesh.load(self.mesh_path, force="mesh", process=False)


@dataclass
class GroundTruth:
    """The ground truth of one benchmark capture."""

    root: Path
    """The capture folder (paths in scene_gt.json are relative to it)."""
    objects: list[GTObject]
    meta: dict
    """The whole scene_gt.json, for extra keys."""

    @property
    def gt_dir(self) -> Path:
        return self.root / "gt"

    @property
    def n_frames(self) -> int:
        return len(sorted((self.gt_dir / "instances").glob("*.png")))

    def instance_path(self, frame_index: int) -> Path:
        return self.gt_dir / "instances" / f"{frame_index:06d}.png"

    def instances(self, frame_index: int) -> np.ndarray:
        """The (H, W) uint16 instance image of a frame."""
        return read_instance_image(self.instance_path(frame_index))

    def instances_of_frame(self, frame) -> np.ndarray:
        """The instance image of a capture frame, found by its colour file's stem
        (``rgb/000012.png`` → ``gt/instances/000012.png``), so subsampled captures still match."""
        return read_instance_image(self.gt_dir / "instances" / f"{Path(frame.name).stem}.png")

    def object_by_value(self, instance_value: int) -> GTObject | None:
        return next((o for o in self.objects if o.instance_value == instance_value), None)

    def camera_poses(self) -> list[np.ndarray] | None:
        """The exact camera-to-world pose per frame, when recorded."""
        cams = self.meta.get("cameras")
        return None if cams is None else [np.asarray(c, dtype=np.float64) for c in cams]

    def background_mesh(self) -> trimesh.Trimesh | None:
        bg = self.meta.get("background")
        if not bg:
            return None
        return trimesh.load(self.root / bg["mesh"], force="mesh", process=False)


def read_instance_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise Fire3DError(f"{path} is missing or unreadable: regenerate the benchmark capture.")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise Fire3DError(f"{path} is not a single-channel 16-bit instance image ({img.dtype}, shape {img.shape}).")
    return img


def write_instance_image(path: Path, instances: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(instances, dtype=np.uint16)):
        raise Fire3DError(f"could not write {path}: check the folder is writable and has space.")


def load_ground_truth(capture_dir: str | Path) -> GroundTruth:
    """Read ``capture_dir/gt/scene_gt.json``; refuses unknown formats or versions."""
    root = Path(capture_dir)
    path = root / "gt" / "scene_gt.json"
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: {root} is not a benchmark capture with ground truth "
                          "(make one with python -m backend.eval.synth).")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Fire3DError(f"{path} is not valid JSON ({exc}): regenerate the benchmark capture.") from None
    if meta.get("format") != GT_FORMAT or meta.get("version") != GT_VERSION:
        raise Fire3DError(f"{path} has format {meta.get('format')!r} version {meta.get('version')!r}; "
                          f"this build reads {GT_FORMAT!r} version {GT_VERSION}.")
    known = {"id", "instance_value", "category", "obb", "mesh"}
    try:
        objects = [GTObject(str(o["id"]), int(o["instance_value"]), str(o.get("category", "object")),
                            OBB.from_json(o["obb"]), root / o["mesh"], {k: v for k, v in o.items() if k not in known})
                   for o in meta.get("objects", [])]
    except (KeyError, TypeError, ValueError) as exc:
        raise Fire3DError(f"{path}: an object entry is malformed ({exc}).") from None
    return GroundTruth(root, objects, meta)


def write_ground_truth(gt_dir: Path, objects: list[dict], meshes: dict[str, trimesh.Trimesh],
                       instance_images: list[np.ndarray], extra: dict | None = None) -> None:
    """Write a ``gt/`` folder into ``gt_dir``.

    ``objects`` are scene_gt.json entries (``mesh`` paths relative to the capture root, e.g.
    ``gt/meshes/chair_0.ply``); ``meshes`` maps those paths to world-space meshes.
    """
    gt_dir = Path(gt_dir)
    (gt_dir / "instances").mkdir(parents=True, exist_ok=True)
    (gt_dir / "meshes").mkdir(exist_ok=True)
    for rel, mesh in meshes.items():
        target = gt_dir.parent / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=False))
    for i, img in enumerate(instance_images):
        write_instance_image(gt_dir / "instances" / f"{i:06d}.png", img)
    meta = {"format": GT_FORMAT, "version": GT_VERSION, **(extra or {}), "objects": objects}
    (gt_dir / "scene_gt.json").write_text(json.dumps(meta, indent=1))
