"""Training examples from the project's scene generator, dev split only.

The split is the generator's (:data:`backend.eval.synth.designs.SPLITS`): dev seeds and designs are
trained on; test seeds, and the designs that exist only in the test split, are never seen in
training. Each generated room is fused exactly as perception fuses
a capture, every fused point takes its ground-truth instance label, and every object gets its
target field: the TSDF of its ground-truth mesh and its ground-truth material on the cubic grid
of :func:`backend.learned.latent.object_grid`. Rooms and their examples are cached as npz
beside the checkpoint (``DIR/data/``), so resuming or training the next network reuses them.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.eval.synth.designs import SPLITS
from backend.geometry import OBB, transform_points
from backend.learned.config import LearnedConfig
from backend.learned.latent import CHANNELS, CubeGrid, object_grid

DEV_SEEDS = SPLITS["dev"].seeds
"""The seeds training may use; every other seed is the test split's (or in no split)."""


def dev_seeds(n: int, start: int = 0) -> list[int]:
    """The dev split's ``n`` seeds from the ``start``-th on."""
    return list(DEV_SEEDS[start:start + n])


@dataclass
class SceneExample:
    """One generated room as the networks see it, with its ground truth."""

    points: np.ndarray
    colors: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    """(N,) index of the ground-truth object each fused point belongs to; −1 background / unlabelled."""
    centers: np.ndarray
    """(G, 3) box centres."""
    yaws: np.ndarray
    extents: np.ndarray
    fields: np.ndarray
    """(G, 6, R, R, R) float16 target fields."""

    def box(self, g: int) -> OBB:
        return OBB.from_yaw(self.centers[g], float(self.yaws[g]), self.extents[g])


def point_features(points: np.ndarray, colors: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N, 9) float32 per-point input of the instance network (xyz in units of 4 m)."""
    return np.concatenate([points / 4.0, colors, normals], axis=1).astype(np.float32)


def condition_points(points: np.ndarray, colors: np.ndarray, normals: np.ndarray, pose: np.ndarray,
                     grid: CubeGrid, n: int, rng: np.random.Generator) -> np.ndarray:
    """(≤ n, 9) float32: an object's observed points in its grid coordinates, with colour and normal."""
    if len(points) > n:
        pick = rng.choice(len(points), n, replace=False)
        points, colors, normals = points[pick], colors[pick], normals[pick]
    inverse = np.linalg.inv(pose)
    local = grid.normalise(transform_points(inverse, points))
    return np.concatenate([np.clip(local, -1, 1), colors, normals @ inverse[:3, :3].T], axis=1).astype(np.float32)


def target_field(mesh, material: dict, pose: np.ndarray, grid: CubeGrid, truncation_voxels: float) -> np.ndarray:
    """(6, R, R, R) float32: the TSDF of a world-space ground-truth mesh and its material on ``grid``."""
    import open3d as o3d

    world = transform_points(pose, grid.positions()).astype(np.float32)
    query = o3d.core.Tensor(world)
    sdf = np.full(len(world), np.inf, np.float32)
    for part in mesh.split(only_watertight=False) or [mesh]:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.asarray(part.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(part.faces, np.uint32)))
        sdf = np.minimum(sdf, scene.compute_signed_distance(query).numpy())  # union of closed parts
    R = grid.resolution
    tsdf = np.clip(sdf / (truncation_voxels * grid.voxel), -1, 1)
    pbr = np.r_[material.get("base_color", [0.5, 0.5, 0.5]), material.get("roughness", 0.6),
                material.get("metallic", 0.0)].astype(np.float32)
    field = np.empty((CHANNELS, R ** 3), np.float32)
    field[0] = tsdf
    field[1:] = pbr[:, None]
    return field.reshape(CHANNELS, R, R, R)


def generate_room(cache: Path, tier: str, seed: int, config: LearnedConfig) -> Path:
    """The generated capture of (tier, seed), made once (the folder name tells rooms of other image sizes,
    frame counts and generator versions apart)."""
    from backend.eval.synth import GENERATOR_VERSION, generate_scene

    width, height = config.image_size
    objects = f"_n{config.scene_objects}" if config.scene_objects else ""
    path = Path(cache) / f"{tier}_{seed}_{width}x{height}_f{config.frames}{objects}_g{GENERATOR_VERSION}"
    if not (path / "capture.json").exists():
        generate_scene(tier, seed, path, width=width, height=height, n_frames=config.frames,
                       n_objects=config.scene_objects)
    return path


def load_example(capture_dir: Path, config: LearnedConfig) -> SceneExample:
    """The training example of one generated room (cached as npz beside it)."""
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.perception.config import PerceptionConfig
    from backend.perception.ground_truth import point_labels
    from backend.perception.pipeline import fuse

    R = config.vae.resolution
    cache = Path(f"{capture_dir}.example{R}.npz")
    if cache.exists():
        with np.load(cache) as z:
            return SceneExample(**{k: z[k] for k in z.files})
    capture = read_capture(capture_dir)
    gt = load_ground_truth(capture_dir)
    cloud = fuse(capture, PerceptionConfig())
    values = point_labels(capture, cloud, gt)
    labels = np.full(len(values), -1, np.int64)
    objects = []
    for obj in gt.objects:
        members = values == obj.instance_value
        if members.sum() >= 5:  # an object nothing saw is not a target (perception cannot find it)
            labels[members] = len(objects)
            objects.append(obj)
    boxes = [OBB.from_yaw(o.obb.center, o.obb.yaw, o.obb.extents) for o in objects]
    fields = [target_field(o.load_mesh(), o.extra.get("material", {}), b.pose, object_grid(b.extents, R),
                           config.vae.truncation_voxels) for o, b in zip(objects, boxes)]
    example = SceneExample(
        points=cloud.points.astype(np.float32), colors=cloud.colors.astype(np.float32),
        normals=cloud.normals.astype(np.float32), labels=labels,
        centers=np.array([b.center for b in boxes]).reshape(-1, 3), yaws=np.array([b.yaw for b in boxes]),
        extents=np.array([b.extents for b in boxes]).reshape(-1, 3),
        fields=np.stack(fields).astype(np.float16) if fields else np.zeros((0, CHANNELS, R, R, R), np.float16))
    np.savez(cache, **example.__dict__)
    return example
