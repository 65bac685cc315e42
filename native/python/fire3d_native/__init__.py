"""FIRE3D native kernels: batched manifold surface nets, quadric decimation, texture baking,
visibility counting and nearest points for carving.

C++17 + OpenMP always; CUDA kernels when the module was built with them (``FIRE3D_CUDA=ON`` or
``AUTO`` at build time) and a GPU is present. Both paths share their per-element code and give
the same results up to float rounding. Every call takes many objects at once (packed batches) and
returns one result per object; batched and one-object-at-a-time calls give identical results.
Long calls release the GIL; pass a :class:`Progress` to read ``done`` / ``total`` objects from
another thread while a call runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from . import _core

Progress = _core.Progress

__all__ = [
    "DeviceError",
    "Mesh",
    "Progress",
    "Texture",
    "bake_textures",
    "built_with_cuda",
    "count_visibility",
    "cuda_available",
    "decimate",
    "get_num_threads",
    "mesh_sdf",
    "mesh_sparse_sdf",
    "nearest_points",
    "plane_sweep_cost",
    "resolve_device",
    "set_num_threads",
]


class DeviceError(RuntimeError):
    """The requested device cannot run the kernels (no GPU, or the module was built without CUDA)."""


class Mesh(NamedTuple):
    """One object's triangle mesh in its own coordinates; outward, counter-clockwise faces."""

    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32


class Texture(NamedTuple):
    """One object's baked atlas (row 0 is the top of the image, glTF UV convention)."""

    base_colour: np.ndarray  # (T, T, 3) uint8 sRGB
    metallic_roughness: np.ndarray  # (T, T, 3) uint8 glTF layout: R = 255 (occlusion 1), G = roughness, B = metallic
    source: np.ndarray  # (T, T) uint8: 0 = seam padding, 1 = fallback attribute (unseen), 2 = observed in frames


def built_with_cuda() -> bool:
    """Whether the CUDA kernels were compiled into this build."""
    return bool(_core.built_with_cuda())


def cuda_available() -> bool:
    """Whether the CUDA kernels can run here: built with CUDA and a CUDA device is visible."""
    return built_with_cuda() and _core.cuda_device_count() > 0


def set_num_threads(n: int) -> None:
    """Number of OpenMP threads the CPU kernels use from now on."""
    _core.set_num_threads(int(n))


def get_num_threads() -> int:
    """Number of OpenMP threads the CPU kernels use."""
    return int(_core.get_num_threads())


def resolve_device(device: str) -> str:
    """'auto' -> 'cuda' when a GPU can run the kernels, else 'cpu'; 'cuda' without one raises DeviceError."""
    if device == "auto":
        return "cuda" if cuda_available() else "cpu"
    if device == "cpu":
        return "cpu"
    if device == "cuda":
        if not built_with_cuda():
            raise DeviceError(
                "device='cuda' but fire3d_native was built without CUDA; rebuild it with FIRE3D_CUDA=ON "
                "(scripts/setup.sh passes the variable through) or use device='cpu'"
            )
        if _core.cuda_device_count() == 0:
            raise DeviceError("device='cuda' but no CUDA device is visible; use device='cpu' or 'auto'")
        return "cuda"
    raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {device!r}")


def _split(packed: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [packed[offsets[b] : offsets[b + 1]] for b in range(len(offsets) - 1)]


def _per_object(values, count: int, width: int, name: str) -> np.ndarray:
    """(count, width) float32 (or (count,) for width 1; a scalar is broadcast to every object)."""
    arr = np.asarray(values, dtype=np.float32)
    if width == 1:
        arr = np.broadcast_to(arr.reshape(-1), (count,)) if arr.size == 1 else arr.reshape(-1)
    else:
        arr = arr.reshape(-1, width)
    if arr.shape[0] != count:
        raise ValueError(f"{name}: expected one entry per object ({count}), got {arr.shape[0]}")
    return np.ascontiguousarray(arr)


def _mesh_packed(values, offsets, dims, origins, voxel_sizes, device, progress) -> list[Mesh]:
    vertices, faces, vertex_offsets, face_offsets = _core.surface_nets(
        np.ascontiguousarray(values, np.float32),
        np.ascontiguousarray(offsets, np.int64),
        np.ascontiguousarray(dims, np.int32),
        origins,
        voxel_sizes,
        resolve_device(device),
        progress,
    )
    return [Mesh(v, f) for v, f in zip(_split(vertices, vertex_offsets), _split(faces, face_offsets))]


def mesh_sdf(
    grids: np.ndarray | Sequence[np.ndarray],
    origins: np.ndarray,
    voxel_sizes: np.ndarray | float,
    device: str = "auto",
    progress: Progress | None = None,
) -> list[Mesh]:
    """Mesh dense SDF grids of many objects in one call (manifold surface nets, QEF vertices).

    grids: a (B, X, Y, Z) array or a sequence of B arrays of any (X, Y, Z) each; sample (x, y, z)
    of object b lies at ``origins[b] + (x, y, z) * voxel_sizes[b]`` in the object's coordinates;
    values are signed distances in those units, negative inside (NaN = outside). Each grid is
    padded with outside samples, so every mesh is closed (watertight, 2-manifold, outward faces)
    and may extend up to one voxel beyond its grid. Ambiguous sign configurations are resolved by
    marking a few outside samples inside (surfaces touching along an edge or corner get joined).
    """
    grids = [np.asarray(g, np.float32) for g in grids]
    if any(g.ndim != 3 for g in grids):
        raise ValueError("mesh_sdf: every grid must be 3-D (X, Y, Z)")
    count = len(grids)
    dims = np.array([g.shape for g in grids], np.int32).reshape(count, 3)
    offsets = np.concatenate([[0], np.cumsum(np.prod(dims, axis=1, dtype=np.int64))])
    values = np.concatenate([g.ravel() for g in grids]) if count else np.zeros(0, np.float32)
    origins = _per_object(origins, count, 3, "origins")
    voxel_sizes = _per_object(voxel_sizes, count, 1, "voxel_sizes")
    return _mesh_packed(values, offsets, dims, origins, voxel_sizes, device, progress)


def mesh_sparse_sdf(
    coords: np.ndarray,
    values: np.ndarray,
    origins: np.ndarray,
    voxel_sizes: np.ndarray | float,
    device: str = "auto",
    progress: Progress | None = None,
) -> list[Mesh]:
    """Mesh sparse SDF voxels of many objects in one call.

    coords: (M, 4) int (b, x, y, z) with b in [0, B) where B = len(origins); values: (M,) signed
    distances (negative inside). Voxel (x, y, z) of object b lies at ``origins[b] + (x, y, z) *
    voxel_sizes[b]``. Voxels not listed are outside, so list every inside voxel and the band around
    the surface. Each object is meshed over the bounding box of its own voxels, so objects of very
    different resolutions cost only their own size. Same guarantees as :func:`mesh_sdf`.
    """
    origins = np.asarray(origins, np.float32).reshape(-1, 3)
    count = origins.shape[0]
    voxel_sizes = _per_object(voxel_sizes, count, 1, "voxel_sizes")
    coords = np.asarray(coords, np.int64).reshape(-1, 4)
    values = np.asarray(values, np.float32).reshape(-1)
    if coords.shape[0] != values.shape[0]:
        raise ValueError("mesh_sparse_sdf: coords and values must have the same length")
    b = coords[:, 0]
    if b.size and (b.min() < 0 or b.max() >= count):
        raise ValueError(f"mesh_sparse_sdf: batch index outside [0, {count})")
    lo = np.zeros((count, 3), np.int64)
    hi = np.zeros((count, 3), np.int64)
    if b.size:
        lo[:] = np.iinfo(np.int64).max
        hi[:] = np.iinfo(np.int64).min
        np.minimum.at(lo, b, coords[:, 1:])
        np.maximum.at(hi, b, coords[:, 1:])
        empty = np.bincount(b, minlength=count) == 0
        lo[empty] = 0
        hi[empty] = 0
    dims = hi - lo + 1
    sizes = np.prod(dims, axis=1)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    packed = np.repeat(voxel_sizes, sizes).astype(np.float32)  # outside = +1 voxel
    local = coords[:, 1:] - lo[b]
    flat = offsets[b] + (local[:, 0] * dims[b, 1] + local[:, 1]) * dims[b, 2] + local[:, 2]
    packed[flat] = values
    shifted = (origins + lo * voxel_sizes[:, None]).astype(np.float32)
    return _mesh_packed(packed, offsets, dims, shifted, voxel_sizes, device, progress)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted outward unit vertex normals of a packed mesh batch (faces as global indices)."""
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices, dtype=np.float64)
    for c in range(3):
        normals[:, c] = np.bincount(faces.ravel(), np.repeat(face_n[:, c], 3), minlength=len(vertices))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.maximum(length, 1e-20)).astype(np.float32)


def bake_textures(
    meshes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    vertex_attributes: Sequence[np.ndarray],
    poses: np.ndarray,
    texture_size: int | Sequence[int],
    rgb: np.ndarray | Sequence[np.ndarray],
    depth: np.ndarray | Sequence[np.ndarray],
    K: np.ndarray,
    T_world_cam: np.ndarray,
    *,
    normals: Sequence[np.ndarray] | None = None,
    depth_tolerance: float = 0.02,
    depth_tolerance_rel: float = 0.01,
    angle_power: float = 2.0,
    min_cos: float = 0.05,
    padding_iterations: int = 16,
    max_views: int = 16,
    device: str = "auto",
    progress: Progress | None = None,
) -> list[Texture]:
    """Bake base colour and metallicRoughness atlases of many objects from posed RGB-D frames.

    meshes: per object (vertices (V, 3) in the object frame, faces (F, 3), uvs (V, 2) in the glTF
    convention: (0, 0) = top-left, texel column = u * T, row = v * T). vertex_attributes: per object
    (V, 5) float in [0, 1]: sRGB colour (the fallback where no frame sees the surface), roughness,
    metallic. poses: (B, 4, 4) object-to-world. texture_size: atlas size T, one for all or per object.
    Frames: rgb (N, H, W, 3) uint8 sRGB, depth (N, H, W) metric z (0/NaN invalid), each an array or a
    sequence of per-frame images (read in place, not packed: a capture's frames need no stacked copy),
    K (N, 3, 3), T_world_cam (N, 4, 4) camera-to-world in OpenCV axes. normals: per-vertex outward normals per
    object (default: area-weighted from the faces).

    A frame contributes to a texel when the texel's surface point passes the depth test
    ``|z - depth| < depth_tolerance + depth_tolerance_rel * z`` and faces the camera (cos > min_cos);
    contributions are averaged in sRGB with weight cos^angle_power / z^2. Texels outside every UV
    triangle are padded by dilation (padding_iterations rounds), then by the mean, so every texel
    is filled and mip-mapping shows no seams. ``max_views`` (0 = all) limits each object to the frames
    that see it largest from well-spread directions, which bounds the cost per texel.
    """
    count = len(meshes)
    if len(vertex_attributes) != count:
        raise ValueError("bake_textures: one vertex_attributes array per mesh")
    verts = [np.asarray(m[0], np.float32).reshape(-1, 3) for m in meshes]
    faces = [np.asarray(m[1], np.int32).reshape(-1, 3) for m in meshes]
    uvs = [np.asarray(m[2], np.float32).reshape(-1, 2) for m in meshes]
    attrs = [np.asarray(a, np.float32).reshape(-1, 5) for a in vertex_attributes]
    vertex_offsets = np.concatenate([[0], np.cumsum([len(v) for v in verts])]).astype(np.int64)
    face_offsets = np.concatenate([[0], np.cumsum([len(f) for f in faces])]).astype(np.int64)

    def cat(parts, width, dtype):
        return np.ascontiguousarray(np.concatenate(parts), dtype) if count else np.zeros((0, width), dtype)

    v_all, f_all = cat(verts, 3, np.float32), cat(faces, 3, np.int32)
    if normals is None:
        global_faces = f_all.astype(np.int64) + np.repeat(vertex_offsets[:-1], np.diff(face_offsets))[:, None]
        n_all = vertex_normals(v_all, global_faces)
    else:
        n_all = cat([np.asarray(n, np.float32).reshape(-1, 3) for n in normals], 3, np.float32)
    sizes = np.broadcast_to(np.asarray(texture_size, np.int32), (count,)).copy()
    colour, mr, source, texel_offsets = _core.bake(
        v_all, n_all, cat(uvs, 2, np.float32), cat(attrs, 5, np.float32), f_all, vertex_offsets, face_offsets,
        np.ascontiguousarray(poses, np.float32).reshape(count, 4, 4),
        sizes,
        [np.ascontiguousarray(image, np.uint8) for image in rgb],
        [np.ascontiguousarray(image, np.float32) for image in depth],
        np.ascontiguousarray(K, np.float32).reshape(-1, 3, 3),
        np.ascontiguousarray(T_world_cam, np.float32).reshape(-1, 4, 4),
        float(depth_tolerance), float(depth_tolerance_rel), float(angle_power), float(min_cos),
        int(padding_iterations), int(max_views),
        resolve_device(device), progress,
    )
    out = []
    for b, T in enumerate(sizes):
        lo, hi = texel_offsets[b], texel_offsets[b + 1]
        out.append(Texture(colour[lo:hi].reshape(T, T, 3), mr[lo:hi].reshape(T, T, 3), source[lo:hi].reshape(T, T)))
    return out


def decimate(
    meshes: Sequence[tuple[np.ndarray, np.ndarray]],
    max_faces: int | Sequence[int],
    *,
    min_normal_cos: float = 0.2,
    progress: Progress | None = None,
) -> list[Mesh]:
    """Quadric edge-collapse decimation of many meshes in one call (CPU, one object per thread).

    meshes: per object (vertices (V, 3), faces (F, 3)); max_faces: the face budget, one for all or per
    object. Closed 2-manifold meshes stay closed and 2-manifold (only edges passing the link condition
    collapse) and keep their winding; no collapse turns a remaining face's normal beyond
    ``min_normal_cos``. An object that cannot reach its budget that way keeps more faces. Returns only
    the vertices still referenced; batched and one-at-a-time calls give identical results.
    """
    count = len(meshes)
    verts = [np.asarray(m[0], np.float32).reshape(-1, 3) for m in meshes]
    faces = [np.asarray(m[1], np.int32).reshape(-1, 3) for m in meshes]
    vertex_offsets = np.concatenate([[0], np.cumsum([len(v) for v in verts])]).astype(np.int64)
    face_offsets = np.concatenate([[0], np.cumsum([len(f) for f in faces])]).astype(np.int64)
    budgets = np.ascontiguousarray(np.broadcast_to(np.asarray(max_faces, np.int64), (count,)))
    v_all = np.ascontiguousarray(np.concatenate(verts)) if count else np.zeros((0, 3), np.float32)
    f_all = np.ascontiguousarray(np.concatenate(faces)) if count else np.zeros((0, 3), np.int32)
    vertices, faces_out, v_off, f_off = _core.decimate(v_all, f_all, vertex_offsets, face_offsets, budgets,
                                                       float(min_normal_cos), progress)
    return [Mesh(v, f) for v, f in zip(_split(vertices, v_off), _split(faces_out, f_off))]


# ---- carving ---------------------------------------------------------------------------------------


def count_visibility(points: np.ndarray, depths: Sequence[np.ndarray], projections: Sequence[np.ndarray],
                     base: float, per_m: float = 0.0, per_m2: float = 0.0, *, normals: np.ndarray | None = None,
                     camera_centres: np.ndarray | None = None, min_facing_cos: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How many depth frames saw each point as free space, surface and occluded (CPU, all cores).

    ``points`` (M, 3) world coordinates; per frame a depth image (H, W) in metres (0 = invalid) and
    a 3×4 projection ``K · T_cam_world[:3]``. A point in front of a camera whose nearest pixel has a
    valid depth ``o`` is free when its own depth ``d`` is less than ``o − tol``, occluded when more
    than ``o + tol``, surface otherwise, with ``tol = base + per_m·o + per_m2·o²``. All maths in
    float32, in the order of ``backend.capture.observations``' NumPy version (identical counts).
    With ``normals`` (M, 3) and ``camera_centres`` (N, 3), a frame counts for a point only where the
    point faces it (cosine to the camera above ``min_facing_cos``, in float64).
    Returns three (M,) int32 arrays: free, surface, occluded. Releases the GIL.
    """
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    depths = [np.asarray(d, np.float32) for d in depths]
    if len(depths) != len(projections):
        raise ValueError("count_visibility: one projection per depth image")
    sizes = np.array([d.shape for d in depths], np.int32).reshape(-1, 2)
    offsets = np.concatenate([[0], np.cumsum([d.size for d in depths])]).astype(np.int64)
    packed = np.concatenate([d.ravel() for d in depths]) if depths else np.zeros(0, np.float32)
    P = np.ascontiguousarray(np.asarray(projections, np.float32).reshape(-1, 3, 4))
    if normals is not None:
        normals = np.ascontiguousarray(normals, dtype=np.float32).reshape(-1, 3)
        centres = np.ascontiguousarray(camera_centres, dtype=np.float64).reshape(-1, 3)
    else:
        centres = np.zeros((0, 3))
    return _core.count_visibility(points, normals, packed, offsets, sizes, P, centres, float(base), float(per_m),
                                  float(per_m2), float(min_facing_cos))


def nearest_points(points: np.ndarray, queries: np.ndarray, max_distance: float | np.ndarray = np.inf
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The nearest of ``points`` (N, 3) to each of ``queries`` (M, 3), exactly (a k-d tree, all cores).

    Returns (distance (M,) float64, index (M,) int64), like SciPy's ``cKDTree.query(k=1)``: the same
    distances (float64 arithmetic in its order, queries read as float32), ties to the lowest index.
    ``max_distance`` (a number, or (M,) one per query): only points closer than it count, and a
    query with none gets distance inf and index N; the search stays within it, so a tight bound is
    cheap. Compact runs of queries run fastest: each starts from the previous answer, and the
    unbounded ones among 64 consecutive queries, when they lie close together (grid samples brick by
    brick), share one candidate search. Releases the GIL.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    queries = np.ascontiguousarray(queries, dtype=np.float32).reshape(-1, 3)
    bounds = np.ascontiguousarray(max_distance, dtype=np.float64).reshape(-1)
    if len(bounds) not in (1, len(queries)):
        raise ValueError(f"nearest_points: max_distance must be one number or one per query "
                         f"({len(queries)}), got {len(bounds)}")
    return _core.nearest(points, queries, bounds)


# ---- stereo ----------------------------------------------------------------------------------------


def plane_sweep_cost(reference: np.ndarray, sources: np.ndarray, homographies: np.ndarray, window: int = 5,
                     keep: int = 2) -> np.ndarray:
    """Plane-sweep matching cost of one grey reference image against S source images, on the CPU.

    ``reference`` (H, W) and ``sources`` (S, H, W) are grey levels; ``homographies`` (S, D, 3, 3) map a
    reference pixel (u, v, 1) onto each source for each of the D planes. Returns (D, H, W) float32: per
    plane and pixel the mean of the ``keep`` cheapest sources' 1 − ZNCC over a ``window`` × ``window``
    neighbourhood (2 where the pixel projects outside a source or behind it). Releases the GIL.
    """
    reference = np.ascontiguousarray(reference, dtype=np.float32)
    sources = np.ascontiguousarray(sources, dtype=np.float32)
    homographies = np.ascontiguousarray(homographies, dtype=np.float64)
    return _core.plane_sweep(reference, sources, homographies, int(window), int(keep))
