"""Reader and validation of the scene folder, version 1 (DESIGN.md, "Scene folder").

bpy-free and independent of ``backend/``: the extension must read a scene folder written by
any backend version that speaks format version 1. Unknown keys are ignored; a different
``format`` or ``version`` is refused with a message saying so.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "fire3d-scene"
VERSION = 1
COLLISION_SHAPES = ("convex_hull", "convex_decomposition", "mesh", "box")
KINDS = ("object", "background")


class SceneFormatError(ValueError):
    """A scene folder that cannot be imported; the message names the file and the problem."""


@dataclass
class Physics:
    dynamic: bool
    mass_kg: float
    friction: float
    restitution: float
    collision: str
    collision_parts: list[str] = field(default_factory=list)
    """GLB paths (relative to the scene folder) of convex pieces when ``collision`` is convex_decomposition."""


@dataclass
class SceneObject:
    id: str
    kind: str
    name: str
    mesh: str
    """GLB path relative to the scene folder (or absolute)."""
    pose: np.ndarray
    """(4, 4) object-to-world, Blender axes (+Z up, metres)."""
    obb: dict | None
    confidence: float
    physics: Physics
    observed_share: float | None = None
    """Share (0–1) of the surface a camera saw; absent in scenes written before it existed."""

    def mesh_path(self, folder: Path) -> Path:
        return Path(folder) / self.mesh


@dataclass
class CameraPath:
    """The capture's camera over the clip (scene.json ``cameras``), in Blender's world frame."""

    width: int
    height: int
    K: np.ndarray
    """(3, 3) pinhole intrinsics, OpenCV convention."""
    sources: list[str]
    """Per frame: the input image's file name, or ``<video>#<frame index>``."""
    T_world_cam: np.ndarray
    """(N, 4, 4) camera-to-world, OpenCV camera axes (x right, y down, z forward)."""


@dataclass
class SceneManifest:
    folder: Path
    engine: str
    capture_path: str
    timings_s: dict
    objects: list[SceneObject]
    cameras: CameraPath | None = None

    @property
    def clip_name(self) -> str:
        """Name of the captured clip (file or folder name), for the collection name."""
        if self.capture_path:
            return Path(self.capture_path.rstrip("/\\")).stem or self.folder.name
        return self.folder.name


def _number(value, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneFormatError(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def parse_object(entry: dict, where: str) -> SceneObject:
    """Validate one ``objects`` entry of scene.json (also the payload of an ``object`` event)."""
    if not isinstance(entry, dict):
        raise SceneFormatError(f"{where}: an object entry must be a JSON object")
    missing = [key for key in ("id", "kind", "mesh", "pose", "physics") if key not in entry]
    if missing:
        raise SceneFormatError(f"{where}: object {entry.get('id', '?')} lacks {', '.join(missing)}")
    obj_id = str(entry["id"])
    where = f"{where}, object {obj_id}"
    kind = entry["kind"]
    if kind not in KINDS:
        raise SceneFormatError(f"{where}: kind must be one of {KINDS}, got {kind!r}")
    try:
        pose = np.asarray(entry["pose"], dtype=np.float64)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise SceneFormatError(f"{where}: pose must be a 4x4 matrix of finite numbers")
    rotation = pose[:3, :3]
    if (
        not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4)
        or abs(np.linalg.det(rotation) - 1.0) > 1e-4
        or not np.allclose(pose[3], [0, 0, 0, 1])
    ):
        raise SceneFormatError(f"{where}: pose must be a rigid transform (rotation + translation)")
    phys = entry["physics"]
    if not isinstance(phys, dict):
        raise SceneFormatError(f"{where}: physics must be a JSON object")
    collision = phys.get("collision", "convex_hull" if kind == "object" else "mesh")
    if collision not in COLLISION_SHAPES:
        raise SceneFormatError(f"{where}: collision must be one of {COLLISION_SHAPES}, got {collision!r}")
    parts = [str(p) for p in phys.get("collision_parts") or []]
    if collision == "convex_decomposition" and not parts:
        raise SceneFormatError(f"{where}: collision is convex_decomposition but collision_parts is empty")
    dynamic = bool(phys.get("dynamic", kind == "object"))
    if kind == "background" and dynamic:
        raise SceneFormatError(f"{where}: the background must not be dynamic")
    physics = Physics(
        dynamic=dynamic,
        mass_kg=_number(phys.get("mass_kg", 1.0), "physics.mass_kg", where),
        friction=_number(phys.get("friction", 0.5), "physics.friction", where),
        restitution=_number(phys.get("restitution", 0.0), "physics.restitution", where),
        collision=collision,
        collision_parts=parts,
    )
    if dynamic and physics.mass_kg <= 0:
        raise SceneFormatError(f"{where}: physics.mass_kg must be positive for a dynamic object")
    return SceneObject(
        id=obj_id,
        kind=kind,
        name=str(entry.get("name") or obj_id),
        mesh=str(entry["mesh"]),
        pose=pose,
        obb=entry.get("obb"),
        confidence=_number(entry.get("confidence", 1.0), "confidence", where),
        physics=physics,
        observed_share=(_number(entry["observed_share"], "observed_share", where)
                        if entry.get("observed_share") is not None else None),
    )


def read_scene(folder: str | Path) -> SceneManifest:
    """Read and validate ``folder/scene.json``; every referenced GLB must exist."""
    folder = Path(folder)
    path = folder / "scene.json"
    if not path.is_file():
        raise SceneFormatError(f"{path} not found; choose a FIRE3D scene folder (it contains scene.json)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SceneFormatError(f"{path} is not readable JSON ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SceneFormatError(f"{path} is not a FIRE3D scene (format is {data.get('format')!r}, not {FORMAT!r})")
    if data.get("version") != VERSION:
        raise SceneFormatError(
            f"{path} is scene format version {data.get('version')!r}; this extension reads version {VERSION}. "
            "Update the extension or re-export the scene"
        )
    if data.get("units", "meters") != "meters" or data.get("up", "+Z") != "+Z":
        raise SceneFormatError(f"{path}: units must be meters and up +Z")
    entries = data.get("objects")
    if not isinstance(entries, list):
        raise SceneFormatError(f"{path}: objects must be a list")
    objects = [parse_object(entry, str(path)) for entry in entries]
    ids = [obj.id for obj in objects]
    if len(set(ids)) != len(ids):
        raise SceneFormatError(f"{path}: object ids are not unique")
    backgrounds = sum(obj.kind == "background" for obj in objects)
    if backgrounds != 1:
        raise SceneFormatError(f"{path}: a scene has exactly one background object, found {backgrounds}")
    for obj in objects:
        for rel in [obj.mesh, *obj.physics.collision_parts]:
            if not (folder / rel).is_file():
                raise SceneFormatError(f"{path}: {rel} (object {obj.id}) is missing from the scene folder")
    capture = data.get("capture") or {}
    timings = {k: float(v) for k, v in (data.get("timings_s") or {}).items() if isinstance(v, (int, float))}
    return SceneManifest(
        folder=folder,
        engine=str(data.get("engine", "")),
        capture_path=str(capture.get("path") or ""),
        timings_s=timings,
        objects=objects,
        cameras=parse_cameras(data.get("cameras"), str(path)),
    )


def parse_cameras(block, where: str) -> CameraPath | None:
    """scene.json's optional ``cameras``; None when absent, an error naming the key when malformed."""
    if block is None:
        return None
    try:
        width, height = int(block["width"]), int(block["height"])
        K = np.asarray(block["K"], dtype=np.float64)
        frames = block["frames"]
        sources = [str(f.get("source", "")) for f in frames]
        poses = np.asarray([f["T_world_cam"] for f in frames], dtype=np.float64)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SceneFormatError(f"{where}: cameras is malformed ({exc!r}); re-export the scene") from None
    if (width < 1 or height < 1 or K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0
            or poses.shape != (len(sources), 4, 4) or not np.all(np.isfinite(poses))):
        raise SceneFormatError(f"{where}: cameras needs width, height, a 3x3 K and a 4x4 T_world_cam per frame")
    return CameraPath(width, height, K, sources, poses)
