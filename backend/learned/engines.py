"""The learned engines behind the stage protocols: ``LearnedPerception`` and ``LearnedReconstruction``.

Both load their networks from the job's checkpoint folder (:mod:`backend.learned.checkpoint`)
when built, run under ``torch.no_grad``, and on CUDA under bf16 autocast. They return the
stage's own types, so meshing, baking, export and Blender never know which engine ran.
"""

import contextlib

import numpy as np
import torch

from backend.capture.types import Capture
from backend.errors import Fire3DError
from backend.geometry import OBB
from backend.learned.checkpoint import load_network, resolve_device, set_threads
from backend.learned.config import LearnedConfig
from backend.learned.data import condition_points, point_features
from backend.learned.latent import object_grid
from backend.perception.types import Instance, Instances
from backend.reconstruction.types import ObjectFields

SUPPORT_TOLERANCE_M = 0.05
"""A predicted box whose bottom is this close to z = 0 rests on the floor."""


def autocast(device: torch.device):
    """bf16 autocast on CUDA; full precision on the CPU."""
    return torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else contextlib.nullcontext()


def _checkpoint(config) -> str:
    if not config.checkpoint:
        from backend.learned.record import missing_checkpoint_message

        raise Fire3DError(missing_checkpoint_message(), code="no_checkpoint")
    return config.checkpoint


def subsample(n_points: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` indices into ``n_points`` points (with repeats only when there are fewer)."""
    if n_points == 0:
        raise Fire3DError("the fused cloud is empty: no valid depth in the capture's frames.", code="bad_input")
    return np.sort(rng.choice(n_points, n, replace=n_points < n))


# --------------------------------------------------------------------------- perception


@torch.no_grad()
def detect(net, points: np.ndarray, colors: np.ndarray, normals: np.ndarray, config: LearnedConfig,
           device: torch.device) -> Instances:
    """Instances of a fused cloud: validity threshold, OBB NMS, masks carried to every point."""
    from scipy.spatial import cKDTree

    from backend.learned.perception_net import BoxBins
    from backend.perception.boxes import nms_3d

    sub = subsample(len(points), net.config.points, np.random.default_rng(config.seed))
    features = torch.from_numpy(point_features(points[sub], colors[sub], normals[sub]))[None].to(device)
    with autocast(device):
        out = {k: v[0].float() for k, v in net(features).items()}
    validity = out["validity"].sigmoid().cpu().numpy()
    centers, yaws, sizes = BoxBins(net.config).decode(out)
    candidates = np.flatnonzero(validity >= config.validity_threshold)
    boxes = [OBB.from_yaw(centers[q], float(yaws[q]), sizes[q]) for q in candidates]
    kept = candidates[nms_3d(boxes, validity[candidates], config.nms_iou)] if len(candidates) else candidates
    # Each subsampled point joins its most likely kept query (if that one wants it); every fused
    # point takes the label of its nearest subsampled point.
    masks = out["masks"][torch.as_tensor(kept, dtype=torch.long, device=out["masks"].device)].sigmoid().cpu().numpy()
    owner = np.full(len(sub), -1)
    if len(kept):
        best = masks.argmax(0)
        owner = np.where(masks.max(0) >= 0.5, best, -1)
    labels = owner[cKDTree(points[sub]).query(points, workers=-1)[1]]
    instances = []
    background = np.flatnonzero(labels < 0)
    if len(background):
        lo, hi = points[background].min(0), points[background].max(0)
        instances.append(Instance("background", "background", 1.0, OBB((lo + hi) / 2, np.eye(3), hi - lo), background))
    for n, q in enumerate(kept):
        box = OBB.from_yaw(centers[q], float(yaws[q]), sizes[q])
        bottom = box.center[2] - box.extents[2] / 2
        instances.append(Instance(f"obj_{n:03d}", "object", float(validity[q]), box, np.flatnonzero(labels == n),
                                  support="background" if bottom < SUPPORT_TOLERANCE_M else None))
    return Instances(points, colors, normals, instances)


class LearnedPerception:
    """The instance network of the job's checkpoint behind the perception engine protocol."""

    def __init__(self, config):
        self.config = config
        set_threads(config.learned.cpu_threads)
        self.device = resolve_device(config.device)
        self.net, _ = load_network(_checkpoint(config), "perception", self.device)

    def perceive(self, capture: Capture, job) -> Instances:
        from backend.perception.pipeline import fuse

        job.report("perception", 0.0, f"fusing {len(capture.frames)} frames")
        cloud = fuse(capture, self.config.perception)
        job.report("perception", 0.5, f"instance network on {len(cloud.points)} points")
        return detect(self.net, cloud.points, cloud.colors, cloud.normals, self.config.learned, self.device)


# --------------------------------------------------------------------------- reconstruction


def _box_sdf(points: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Signed distance to the object-frame box [−x/2, x/2] × [−y/2, y/2] × [0, z] (negative inside)."""
    q = np.abs(points - np.array([0.0, 0.0, extents[2] / 2])) - extents / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


@torch.no_grad()
def sample_fields(vae, flow, conditions: list[np.ndarray], keys: list[int], config: LearnedConfig,
                  device: torch.device, before_chunk=None) -> np.ndarray:
    """(n, 6, R, R, R) decoded fields of n objects from their condition points, ``batch_objects`` at a time.

    The objects of a chunk are one packed batch: their points concatenated with a batch-index
    column. ``keys`` seed each object's noise, so the result does not depend on the chunking.
    ``before_chunk(done, total)`` is called before each chunk (a job reports progress there, and a
    cancelled job raises ``Cancelled`` there, so it stops between chunks).
    """
    out = []
    for start in range(0, len(conditions), config.batch_objects):
        if before_chunk is not None:
            before_chunk(start, len(conditions))
        chunk = conditions[start:start + config.batch_objects]
        points = torch.from_numpy(np.concatenate(chunk) if chunk else np.zeros((0, 9), np.float32)).to(device)
        batch = torch.from_numpy(np.repeat(np.arange(len(chunk)), [len(c) for c in chunk])).to(device)
        with autocast(device):
            shape, material = flow.sample(points, batch, keys[start:start + len(chunk)], config.steps,
                                          config.guidance, config.seed)
            out.append(vae.decode(shape, material).float().cpu().numpy())
    R = vae.config.resolution
    return np.concatenate(out) if out else np.zeros((0, 6, R, R, R), np.float32)


def generate_fields(vae, flow, instances: Instances, config: LearnedConfig, device: torch.device,
                    job=None) -> ObjectFields:
    """:class:`ObjectFields` of every object of ``instances``, generated from its observed points
    (``job``: progress and cancellation between sampling chunks)."""
    R, trunc = vae.config.resolution, vae.config.truncation_voxels
    objects = instances.objects
    grids = [object_grid(inst.obb.extents, R) for inst in objects]
    conditions = [condition_points(instances.points[i.point_indices], instances.colors[i.point_indices],
                                   instances.normals[i.point_indices], i.obb.pose, g, flow.config.condition_points,
                                   np.random.default_rng([config.seed, k]))
                  for k, (i, g) in enumerate(zip(objects, grids))]
    def before_chunk(done: int, total: int) -> None:
        if job is not None:
            job.report("reconstruction", done / total, f"sampled {done} of {total} objects")
            job.check()  # a cancel that came with this report stops before the chunk, not after it

    fields = sample_fields(vae, flow, conditions, list(range(len(objects))), config, device, before_chunk)
    sdf, attributes = [], []
    for inst, g, f in zip(objects, grids, fields):
        field = f[0].reshape(-1) * trunc * g.voxel
        # Nothing outside the perceived box: the base lands flat on the support.
        sdf.append(np.maximum(field, _box_sdf(g.positions(), inst.obb.extents)).astype(np.float32))
        attributes.append(f[1:].reshape(5, -1).T.astype(np.float32))
    n = len(objects)
    return ObjectFields(
        ids=[i.id for i in objects], kinds=["object"] * n, names=[i.id.replace("obj_", "object_") for i in objects],
        poses=np.stack([i.obb.pose for i in objects]) if n else np.zeros((0, 4, 4)),
        obbs=[i.obb for i in objects], confidences=np.array([i.score for i in objects], np.float32),
        dims=np.full((n, 3), R, np.int32), origin=np.array([g.origin for g in grids], np.float32).reshape(n, 3),
        voxel_size=np.array([g.voxel for g in grids], np.float32),
        offsets=np.arange(n + 1, dtype=np.int64) * R ** 3,
        sdf=np.concatenate(sdf) if n else np.zeros(0, np.float32),
        attributes=np.concatenate(attributes) if n else np.zeros((0, 5), np.float32))


class LearnedReconstruction:
    """The VAE and cascaded flow of the job's checkpoint behind the reconstruction engine protocol."""

    def __init__(self, config):
        self.config = config
        set_threads(config.learned.cpu_threads)
        self.device = resolve_device(config.device)
        folder = _checkpoint(config)
        self.vae, _ = load_network(folder, "vae", self.device)
        self.flow, _ = load_network(folder, "flow", self.device)

    def reconstruct(self, capture: Capture, instances: Instances, job) -> ObjectFields:
        job.report("reconstruction", 0.0, f"sampling {len(instances.objects)} objects in packed batches")
        return generate_fields(self.vae, self.flow, instances, self.config.learned, self.device, job)
