"""Voxel fields → textured object assets: meshing, decimation, UV atlases, texture baking.

Meshing, decimation and baking are single native calls over every object of the scene (packed
batches); unwrapping runs per object on the already small meshes.
"""

import concurrent.futures
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from backend.capture.types import Capture
from backend.errors import Fire3DError
from backend.geometry import OBB, transform_points, vertex_normals
from backend.meshing.config import MeshingConfig
from backend.meshing.observed import observed_vertices
from backend.meshing.types import ObjectAsset
from backend.meshing.uv import box_charts, xatlas_charts
from backend.reconstruction.room import RoomShell
from backend.reconstruction.types import ObjectFields


def _native():
    try:
        import fire3d_native
    except ImportError:
        raise Fire3DError("the native module fire3d_native is not installed in the backend environment: "
                          "run scripts/setup.sh to build it.", code="setup") from None
    return fire3d_native


def _run_reporting(call, counter, job, stage: str, what: str):
    """Run a native call (which releases the GIL) on a worker thread, reporting its counter.

    A cancellation raised by ``job.report`` takes effect once the call returns: native work cannot
    be interrupted halfway, and no thread is left running behind the caller's back.
    """
    if job is None:
        return call()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        future = pool.submit(call)
        stop = None
        while True:
            try:
                result = future.result(timeout=0.25)
                break
            except concurrent.futures.TimeoutError:
                if stop is None and counter.total:
                    try:
                        job.report(stage, counter.done / counter.total, f"{counter.done}/{counter.total} {what}")
                    except BaseException as exc:  # Cancelled: finish the call, then raise
                        stop = exc
    if stop is not None:
        raise stop
    return result


def finest_footprints(capture: Capture, meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                      share: float = 0.2, samples: int = 512) -> np.ndarray:
    """Per mesh (vertices and faces in its own frame, object-to-world pose): the finest pixel
    footprint, in metres on the surface, that at least ``share`` of its seen surface gets from some
    frame (z / f at the frame that sees a point closest, within the image), from ``samples``
    area-weighted surface points. A texel finer than that holds no detail the capture has, so it
    sizes the texture atlas. Occlusion is ignored: it can only make the footprint look finer, never
    coarser. inf where no frame sees the mesh."""
    frames = [f for f in capture.frames if f.K is not None and f.T_world_cam is not None]
    out = np.full(len(meshes), np.inf)
    if not frames:
        return out
    T = np.stack([f.T_world_cam for f in frames])
    R, t = T[:, :3, :3], T[:, :3, 3]
    K = np.stack([f.K for f in frames])
    size = np.array([[f.width, f.height] for f in frames], np.float64)
    for b, (vertices, faces, pose) in enumerate(meshes):
        if len(faces) == 0:
            continue
        points = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), samples, seed=0)[0]
        world = transform_points(pose, points)
        cam = (world[None] - t[:, None]) @ R  # (frames, points, 3): R^T (p - t) for every frame
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[:, None, 0, 0] * cam[..., 0] / z + K[:, None, 0, 2]
            v = K[:, None, 1, 1] * cam[..., 1] / z + K[:, None, 1, 2]
        inside = (z > 0.05) & (u >= 0) & (v >= 0) & (u < size[:, None, 0]) & (v < size[:, None, 1])
        footprint = np.where(inside, z / K[:, None, 0, 0], np.inf).min(axis=0)
        seen = footprint[np.isfinite(footprint)]
        if len(seen):
            out[b] = float(np.quantile(seen, share))
    return out


def faces_no_camera_sees(vertices: np.ndarray, faces: np.ndarray, pose: np.ndarray,
                         camera_centres: np.ndarray) -> np.ndarray:
    """Per face, whether it faces away from every camera centre (a room shell's outside and the
    underside of its floor slab, seen from cameras inside the room)."""
    tri = transform_points(pose, np.asarray(vertices, np.float64)[np.asarray(faces)].reshape(-1, 3)).reshape(-1, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    towards = np.einsum("fk,cfk->cf", normal, camera_centres[:, None] - tri.mean(axis=1)[None])
    return ~np.any(towards > 0, axis=0)


def _sample_attributes(fields: ObjectFields, b: int, points: np.ndarray) -> np.ndarray:
    """Attributes of object ``b``'s grid at its nearest sample to each object-frame point."""
    _, attrs = fields.grid(b)
    idx = np.round((points - fields.origin[b]) / fields.voxel_size[b]).astype(np.int64)
    idx = np.clip(idx, 0, fields.dims[b] - 1)
    return attrs[idx[:, 0], idx[:, 1], idx[:, 2]]


@dataclass
class _Mesh:
    id: str
    kind: str
    name: str
    pose: np.ndarray
    obb: OBB
    confidence: float
    vertices: np.ndarray
    faces: np.ndarray
    attributes: np.ndarray
    texture_size: int
    uvs: np.ndarray | None = None
    normals: np.ndarray | None = None


def build_assets(capture: Capture, fields: ObjectFields, room: RoomShell | None, config: MeshingConfig | None = None,
                 *, device: str = "auto", room_attributes: np.ndarray | None = None, job=None,
                 geometry_ready: Callable[[list[ObjectAsset]], None] | None = None) -> tuple[list[ObjectAsset], dict]:
    """Textured assets for every object of ``fields`` (plus the room shell) and stage timings.

    ``device``: ``auto``, ``cpu`` or ``cuda`` for the native kernels.
    ``geometry_ready``: called with the assets' closed surfaces once they are meshed (no UVs or
    textures yet: unwrapping only splits vertices along chart seams), so work on the geometry can run
    while they are unwrapped and baked.
    """
    cfg = config or MeshingConfig()
    native = _native()
    timings: dict[str, float] = {}

    t = time.perf_counter()
    meshes = native.mesh_sdf([fields.grid(b)[0] for b in range(len(fields))], fields.origin, fields.voxel_size,
                             device=device) if len(fields) else []
    # Quadric edge collapses that keep the closed surface-nets meshes closed and 2-manifold.
    meshes = native.decimate(meshes, cfg.max_faces) if meshes else []
    items: list[_Mesh] = []
    for b, (v, f) in enumerate(meshes):
        if len(f) == 0:
            continue  # nothing solid survived carving: no object to export
        items.append(_Mesh(fields.ids[b], fields.kinds[b], fields.names[b], fields.poses[b], fields.obbs[b],
                           float(fields.confidences[b]), v, f, _sample_attributes(fields, b, v), cfg.texture_size))
    if room is not None:
        attrs = room_attributes if room_attributes is not None else np.tile(
            np.array([0.6, 0.6, 0.6, 0.8, 0.0], np.float32), (len(room.vertices), 1))
        items.append(_Mesh("background", "background", "background", room.obb.pose, room.obb, 1.0,
                           room.vertices, room.faces, attrs, cfg.background_texture_size))
    timings["meshing"] = time.perf_counter() - t
    if geometry_ready is not None:
        geometry_ready([ObjectAsset(id=m.id, kind=m.kind, vertices=m.vertices.astype(np.float32),
                                    faces=m.faces.astype(np.int32), uvs=None, base_color=None, metallic_roughness=None,
                                    pose=np.asarray(m.pose, np.float64), obb=m.obb, confidence=m.confidence,
                                    name=m.name) for m in items])
    if job is not None:
        job.report("uv", 0.0, f"unwrapping {len(items)} meshes")

    t = time.perf_counter()
    unwrap = box_charts if cfg.uv_method == "box" else xatlas_charts
    texels = (finest_footprints(capture, [(m.vertices, m.faces, m.pose) for m in items]) if cfg.texture_fit == "capture"
              else np.full(len(items), np.nan))
    posed = [f.T_world_cam[:3, 3] for f in capture.frames if f.T_world_cam is not None]
    centres = np.array(posed, float).reshape(-1, 3)
    for m, texel in zip(items, texels):
        # Normals of the closed mesh, before chart seams split its vertices, so shading stays smooth.
        normals = vertex_normals(m.vertices, m.faces)
        # An object's unseen sides are textured from its predicted material; the room shell's
        # outside only ever shows the fallback colour, so it gets next to no texture space.
        hidden = (faces_no_camera_sees(m.vertices, m.faces, m.pose, centres)
                  if m.kind == "background" and len(centres) else None)
        vmap, faces, uvs, m.texture_size = unwrap(m.vertices, m.faces, m.texture_size, cfg.uv_padding,
                                                  texel_m=float(texel) if np.isfinite(texel) else None, hidden=hidden)
        m.vertices, m.faces, m.attributes, m.normals = m.vertices[vmap], faces, m.attributes[vmap], normals[vmap]
        m.uvs = uvs
    timings["uv"] = time.perf_counter() - t
    if job is not None:
        job.report("baking", 0.0, f"baking {len(items)} textures")

    assets = [
        ObjectAsset(id=m.id, kind=m.kind, vertices=m.vertices.astype(np.float32), faces=m.faces.astype(np.int32),
                    uvs=m.uvs, base_color=None, metallic_roughness=None, pose=np.asarray(m.pose, np.float64),
                    obb=m.obb, normals=m.normals, confidence=m.confidence, name=m.name)
        for m in items
    ]

    t = time.perf_counter()
    if items:
        frames = capture.frames
        # The frames' own images, not a stacked copy (130 MB for 60 frames at 640x480).
        rgb = [f.rgb for f in frames]
        depth = [f.depth for f in frames]
        K = np.stack([f.K for f in frames]).astype(np.float32)
        T = np.stack([f.T_world_cam for f in frames]).astype(np.float32)
        counter = native.Progress()
        bake = functools.partial(
            native.bake_textures,
            [(m.vertices, m.faces, m.uvs) for m in items], [m.attributes for m in items],
            np.stack([m.pose for m in items]), [m.texture_size for m in items],
            rgb, depth, K, T, normals=[m.normals for m in items],
            depth_tolerance=cfg.depth_tolerance, depth_tolerance_rel=cfg.depth_tolerance_rel,
            max_views=cfg.max_views, device=device, progress=counter)
        for asset, texture in zip(assets, _run_reporting(bake, counter, job, "baking", "textures"), strict=True):
            asset.base_color, asset.metallic_roughness = texture[0], texture[1]
    timings["baking"] = time.perf_counter() - t

    observed = observed_vertices(capture, [a.vertices for a in assets], [a.normals for a in assets],
                                 [a.pose for a in assets], cfg)
    for asset, seen in zip(assets, observed):
        asset.observed = seen
    return assets, timings
