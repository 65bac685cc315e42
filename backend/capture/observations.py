"""Observation utilities the later stages share: back-projection, fused clouds, visibility, TSDF."""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from backend.capture.types import Capture, Frame


def backproject(frame: Frame, stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points of a frame's valid depth pixels.

    Returns ``(points (N, 3) float64 world, colors (N, 3) float32 in [0, 1], pixels (N, 2)
    int32 (u, v))`` for every ``stride``-th pixel with depth > 0.
    """
    if frame.depth is None or frame.K is None or frame.T_world_cam is None:
        raise ValueError(f"{frame.name}: back-projection needs depth, K and a pose")
    depth = frame.depth[::stride, ::stride]
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    u = u * stride
    v = v * stride
    K = frame.K
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    cam = np.stack([x, y, z], axis=1)
    T = frame.T_world_cam
    points = cam @ T[:3, :3].T + T[:3, 3]
    colors = frame.rgb[v, u].astype(np.float32) / 255.0
    return points, colors, np.stack([u, v], axis=1).astype(np.int32)


def _require_posed_depth(frame: Frame) -> None:
    if frame.depth is None or frame.K is None or frame.T_world_cam is None:
        raise ValueError(f"{frame.name}: this needs depth, K and a pose")


# --------------------------------------------------------------------------- voxel grouping


@dataclass
class VoxelGroups:
    """Points grouped by the voxel they fall in (the result of :func:`voxel_downsample`)."""

    points: np.ndarray
    """(V, 3) mean of the input points in each occupied voxel."""
    attributes: tuple[np.ndarray, ...]
    """Each input attribute averaged per voxel, in the order given."""
    inverse: np.ndarray
    """(N,) int64: the voxel (row of ``points``) each input point fell in."""
    counts: np.ndarray
    """(V,) int64: how many input points fell in each voxel."""


def _voxel_keys(points: np.ndarray, voxel_size: float, headroom: int = 1) -> np.ndarray:
    """One int64 per point, equal exactly for points in the same voxel (times ``headroom`` fits)."""
    cells = np.floor(points / voxel_size).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    if np.prod(span.astype(np.float64)) * headroom >= 2.0**62:
        raise ValueError(f"voxel size {voxel_size} m is too small for a cloud this large")
    return (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]


def _group_sorted(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort order of ``keys`` and the offsets (in sorted order) where each run of equal keys starts."""
    order = np.argsort(keys)
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    return order, starts


def _mean_sorted(values: np.ndarray, order: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    sums = np.add.reduceat(values[order].astype(np.float64, copy=False), starts, axis=0)
    return sums / counts.reshape((-1,) + (1,) * (values.ndim - 1))


def voxel_downsample(points: np.ndarray, voxel_size: float, *attributes: np.ndarray) -> VoxelGroups:
    """Average ``points`` and per-point ``attributes`` over the cells of a ``voxel_size`` grid.

    The returned ``inverse`` maps every input point to its voxel, so per-voxel results (labels,
    scores) can be spread back to the input points as ``result[groups.inverse]``.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return VoxelGroups(points.reshape(0, 3), tuple(np.asarray(a)[:0] for a in attributes), empty, empty)
    order, starts = _group_sorted(_voxel_keys(points, voxel_size))
    counts = np.diff(np.r_[starts, len(points)])
    inverse = np.empty(len(points), dtype=np.int64)
    inverse[order] = np.repeat(np.arange(len(starts)), counts)
    means = _mean_sorted(points, order, starts, counts)
    attrs = tuple(_mean_sorted(np.asarray(a), order, starts, counts) for a in attributes)
    return VoxelGroups(means, attrs, inverse, counts)


# --------------------------------------------------------------------------- fused cloud


@dataclass
class FusedCloud:
    """All frames' depth fused into one voxel-downsampled coloured cloud with normals.

    Each point keeps one representative observation (``frame``, ``pixel``): the input pixel
    whose back-projection lies closest to the point, so a stage can go back to the image.
    """

    points: np.ndarray
    """(N, 3) float64 world positions (mean of the observations in the voxel)."""
    colors: np.ndarray
    """(N, 3) float32 in [0, 1], mean colour of the observations."""
    normals: np.ndarray
    """(N, 3) float32 unit normals, facing the camera of the representative observation."""
    frame: np.ndarray
    """(N,) int32 index into ``capture.frames`` of the representative observation."""
    pixel: np.ndarray
    """(N, 2) int32 (u, v) of the representative observation in that frame."""
    view_count: np.ndarray
    """(N,) int32 number of distinct frames that observed the voxel."""
    voxel_size: float

    def __len__(self) -> int:
        return len(self.points)


def _frame_observations(frame: Frame, stride: int, depth_max: float | None, max_jump: float):
    """Valid pixels of one frame: world points, world normals facing the camera, colours, (u, v).

    Normals come straight from the depth gradient: for p = z·(x̂, ŷ, 1) with x̂ = (u−cx)/fx,
    ŷ = (v−cy)/fy, the cross product ∂p/∂v × ∂p/∂u is proportional to
    (fx·z_u, fy·z_v, −(z + fx·z_u·x̂ + fy·z_v·ŷ)), facing the camera; no 3D neighbour search.
    A pixel whose four neighbours are not all valid and on its surface (relative depth jump
    below ``max_jump``) gets the normal facing its camera instead.
    """
    K = frame.K
    fx, fy = K[0, 0] / stride, K[1, 1] / stride
    depth = np.asarray(frame.depth[::stride, ::stride], dtype=np.float32)
    h, w = depth.shape
    valid = depth > 0
    if depth_max is not None:
        valid &= depth <= depth_max
    z = np.where(valid, depth, np.float32(np.nan))
    u = np.arange(0, frame.width, stride)[:w]
    v = np.arange(0, frame.height, stride)[:h]
    rx = ((u - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    ry = ((v - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]

    # Central differences (per strided pixel); NaN marks missing neighbours.
    zp = np.pad(z, 1, constant_values=np.nan)
    left, right, up, down = zp[1:-1, :-2], zp[1:-1, 2:], zp[:-2, 1:-1], zp[2:, 1:-1]
    limit = max_jump * z
    smooth = ((np.abs(right - z) < limit) & (np.abs(left - z) < limit)
              & (np.abs(down - z) < limit) & (np.abs(up - z) < limit))
    zu = (right - left) * np.float32(0.5 * fx)
    zv = (down - up) * np.float32(0.5 * fy)
    nx, ny = zu, zv
    nz = -(z + zu * rx + zv * ry)
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    smooth &= length > 0
    # Facing the camera without a usable gradient: minus the viewing ray.
    ray_len = np.sqrt(rx * rx + ry * ry + 1)
    safe = np.where(smooth, length, 1)
    nx = np.where(smooth, nx / safe, -rx / ray_len)
    ny = np.where(smooth, ny / safe, -ry / ray_len)
    nz = np.where(smooth, nz / safe, -1 / ray_len)

    flat = np.flatnonzero(valid)
    vv, uu = np.divmod(flat, w)
    zs = depth.ravel()[flat]
    cam = np.stack([rx[0, uu] * zs, ry[vv, 0] * zs, zs], axis=1)
    normals = np.stack([nx.ravel()[flat], ny.ravel()[flat], nz.ravel()[flat]], axis=1)
    R = frame.T_world_cam[:3, :3].astype(np.float32)
    t = frame.T_world_cam[:3, 3].astype(np.float32)
    pixels = np.stack([u[uu], v[vv]], axis=1).astype(np.int32)
    colors = np.take(frame.rgb[::stride, ::stride].reshape(-1, 3), flat, axis=0)
    return cam @ R.T + t, normals @ R.T, colors, pixels


def _sorted_by_voxel(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Stable sort order of ``points`` by voxel, and the sorted offsets where each voxel starts.

    Packs (voxel key, point index) into one int64 so a plain ``np.sort`` (SIMD, several times
    faster than ``argsort``) does the work; points of one voxel keep their input order.
    """
    # Column by column: axis-0 reductions over an (N, 3) array are several times slower.
    keys = np.zeros(len(points), dtype=np.int64)
    span = np.ones(3, dtype=np.int64)
    for axis in range(3):
        cell = np.floor(points[:, axis] * np.float32(1.0 / voxel_size)).astype(np.int64)
        lo, hi = cell.min(), cell.max()
        span[axis] = hi - lo + 1
        keys *= span[axis]
        keys += cell - lo
    n = len(points)
    index_bits = max(int(n).bit_length(), 1)
    key_bits = int(np.prod(span.astype(object))).bit_length()
    if key_bits + index_bits <= 63:
        packed = np.sort((keys << index_bits) | np.arange(n, dtype=np.int64))
        order = packed & ((1 << index_bits) - 1)
        sorted_keys = packed >> index_bits
    elif key_bits <= 63:
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
    else:
        raise ValueError(f"voxel size {voxel_size} m is too small for a cloud this large")
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    return order, starts


def fuse_point_cloud(
    capture: Capture,
    voxel_size: float = 0.01,
    stride: int = 1,
    frames: list[int] | None = None,
    depth_max: float | None = None,
    max_depth_jump: float = 0.05,
) -> FusedCloud:
    """Fuse the depth of ``frames`` (default all) into one voxel-downsampled cloud.

    Every ``stride``-th pixel of every frame is back-projected; observations are averaged per
    ``voxel_size`` voxel. Cost grows with the number of observations (about 1 µs each on one
    core), so for 60 frames at 320×240 ``stride=2`` is ~4× faster and loses little: the
    frames overlap many times over. Depth beyond ``depth_max`` metres is ignored. ``max_depth_jump`` is
    the relative depth change between neighbouring pixels treated as an occlusion edge.
    """
    indices = list(range(len(capture.frames))) if frames is None else list(frames)
    parts = []
    for i in indices:
        frame = capture.frames[i]
        _require_posed_depth(frame)
        parts.append(_frame_observations(frame, stride, depth_max, max_depth_jump))
    n_obs = sum(len(p[0]) for p in parts)
    if n_obs == 0:
        z3 = np.zeros((0, 3), np.float32)
        return FusedCloud(z3.astype(np.float64), z3, z3, np.zeros(0, np.int32), np.zeros((0, 2), np.int32),
                          np.zeros(0, np.int32), voxel_size)
    points = np.concatenate([p[0] for p in parts])
    order, starts = _sorted_by_voxel(points, voxel_size)
    counts = np.diff(np.r_[starts, n_obs])
    frame_sorted = np.take(np.repeat(np.array(indices, np.int32), [len(p[0]) for p in parts]), order)

    points_sorted = np.take(points, order, axis=0)
    del points
    # float32 sums are exact enough: a voxel holds at most a few hundred observations.
    mean_points = np.add.reduceat(points_sorted, starts, axis=0).astype(np.float64) / counts[:, None]
    colors = np.take(np.concatenate([p[2] for p in parts]), order, axis=0)
    mean_colors = (np.add.reduceat(colors.astype(np.float32), starts, axis=0) / (255.0 * counts[:, None]))
    normal_sum = np.add.reduceat(np.take(np.concatenate([p[1] for p in parts]), order, axis=0), starts, axis=0)
    # Input order is frame-major and the sort is stable, so frames ascend within a voxel.
    new_frame = np.r_[True, frame_sorted[1:] != frame_sorted[:-1]]
    new_frame[starts] = True
    view_count = np.add.reduceat(new_frame.astype(np.int32), starts)

    # Representative observation: the one nearest the voxel's mean point (first on ties).
    offset = points_sorted - np.repeat(mean_points.astype(np.float32), counts, axis=0)
    dist = np.einsum("ij,ij->i", offset, offset)
    nearest = np.minimum.reduceat(dist, starts)
    candidates = np.flatnonzero(dist <= np.repeat(nearest, counts))
    voxel_of_candidate = np.searchsorted(starts, candidates, side="right") - 1
    first = np.r_[True, voxel_of_candidate[1:] != voxel_of_candidate[:-1]]
    rep_sorted = candidates[first]
    rep = order[rep_sorted]
    pixels = np.concatenate([p[3] for p in parts])[rep]
    rep_frame = frame_sorted[rep_sorted]

    # Opposite-facing observations (a thin sheet seen from both sides) can cancel; then the
    # normal is the one facing the representative's camera, fixed just below.
    length = np.linalg.norm(normal_sum, axis=1, keepdims=True)
    mean_normals = np.where(length > 1e-3 * counts[:, None], normal_sum / np.maximum(length, 1e-12),
                            normal_sum)
    degenerate = length[:, 0] <= 1e-3 * counts
    cam_centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    to_camera = (cam_centres[rep_frame] - mean_points).astype(np.float32)
    if degenerate.any():
        mean_normals[degenerate] = to_camera[degenerate] / np.linalg.norm(to_camera[degenerate], axis=1,
                                                                          keepdims=True)
    facing_away = np.einsum("ij,ij->i", mean_normals, to_camera) < 0
    mean_normals[facing_away] *= -1
    return FusedCloud(mean_points, mean_colors.astype(np.float32), mean_normals.astype(np.float32),
                      rep_frame.astype(np.int32), pixels, view_count.astype(np.int32), voxel_size)


# --------------------------------------------------------------------------- visibility


class Visibility(IntEnum):
    """How one frame saw a 3D point."""

    FREE = 0
    """In front of the observed surface by more than the margin: the camera looked through it."""
    SURFACE = 1
    """Within the margin of the observed depth."""
    OCCLUDED = 2
    """Behind the observed surface: hidden from this frame."""
    UNOBSERVED = 3
    """Outside the image, behind the camera, or where the depth is invalid."""


@dataclass
class DepthMargin:
    """Depth tolerance of a visibility test, growing with depth like sensor noise."""

    base: float = 0.02
    """Metres of tolerance at any depth."""
    per_m2: float = 0.005
    """Extra tolerance per square metre of depth (structured-light/ToF noise grows with z²)."""
    per_m: float = 0.0
    """Extra tolerance per metre of depth (the baking tolerance's form, MeshingConfig.depth_tolerance_rel)."""

    def at(self, depth: np.ndarray) -> np.ndarray:
        return self.base + self.per_m * depth + self.per_m2 * depth * depth


def _classify_planar(frame: Frame, xyz: tuple[np.ndarray, np.ndarray, np.ndarray], margin: DepthMargin) -> np.ndarray:
    """:class:`Visibility` codes for points given as three coordinate arrays (fast contiguous maths)."""
    _require_posed_depth(frame)
    x, y, z = xyz
    dtype = x.dtype
    # One 3×4 product gives (u·d, v·d, d) straight from world coordinates.
    P = (frame.K @ np.linalg.inv(frame.T_world_cam)[:3]).astype(dtype)
    d = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3]
    in_front = d > 1e-6
    inv_d = np.float32(1) / np.where(in_front, d, 1)
    u = np.floor((P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3]) * inv_d + 0.5)
    v = np.floor((P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3]) * inv_d + 0.5)
    h, w = frame.depth.shape
    inside = in_front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pixel = np.where(inside, v * w + u, 0).astype(np.int64)
    observed = np.take(np.asarray(frame.depth, dtype=np.float32).ravel(), pixel)
    seen = inside & (observed > 0)
    gap = d - observed
    tol = margin.at(observed)
    # Codes: FREE 0, SURFACE 1, OCCLUDED 2, UNOBSERVED 3.
    code = (gap >= -tol).astype(np.uint8) + (gap > tol)
    return np.where(seen, code, np.uint8(Visibility.UNOBSERVED))


def _planar(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = np.asarray(points)
    dtype = np.float32 if points.dtype == np.float32 else np.float64
    planar = np.ascontiguousarray(points.T, dtype=dtype)
    return planar[0], planar[1], planar[2]


def classify_visibility(frame: Frame, points: np.ndarray, margin: DepthMargin | None = None) -> np.ndarray:
    """(M,) uint8 :class:`Visibility` of world ``points`` (M, 3) in one frame.

    The point is projected to its nearest pixel and its z-depth compared with that pixel's
    observed depth, within ``margin`` (default :class:`DepthMargin`).
    """
    return _classify_planar(frame, _planar(points), margin or DepthMargin())


@dataclass
class VisibilityCounts:
    """Per point, over all frames: how many frames saw it as each :class:`Visibility` class."""

    free: np.ndarray
    """(M,) int32 frames that looked through the point (evidence it is empty space)."""
    surface: np.ndarray
    """(M,) int32 frames whose observed surface passes through the point."""
    occluded: np.ndarray
    """(M,) int32 frames in which the point lies hidden behind an observed surface."""

    @property
    def observed(self) -> np.ndarray:
        """(M,) frames that had the point in view with valid depth."""
        return self.free + self.surface + self.occluded


def count_visibility(
    capture: Capture,
    points: np.ndarray,
    margin: DepthMargin | None = None,
    frames: list[int] | None = None,
    *,
    normals: np.ndarray | None = None,
    min_facing_cos: float = 0.0,
) -> VisibilityCounts:
    """Classify ``points`` (M, 3) in every frame (or ``frames``) and count the classes.

    This is visibility carving's evidence: a voxel with ``free > 0`` was seen through.
    Pass float32 points for speed: they are counted in the native module (the same float32
    arithmetic as :func:`classify_visibility`, identical counts); float64 points in NumPy.
    With ``normals`` (M, 3; float32 points only), a frame counts for a point only where the point
    faces its camera: the cosine between the normal and the direction to the camera centre is
    above ``min_facing_cos``.
    """
    margin = margin or DepthMargin()
    indices = range(len(capture.frames)) if frames is None else frames
    if normals is not None and np.asarray(points).dtype != np.float32:
        raise ValueError("count_visibility: normals need float32 points")
    if np.asarray(points).dtype == np.float32:
        return _count_visibility_native(capture, points, margin, indices, normals, min_facing_cos)
    xyz = _planar(points)
    counts = np.zeros((4, len(xyz[0])), np.int32)
    for i in indices:
        code = _classify_planar(capture.frames[i], xyz, margin)
        counts[0] += code == Visibility.FREE
        counts[1] += code == Visibility.SURFACE
        counts[2] += code == Visibility.OCCLUDED
    free, surface, occluded = counts[0], counts[1], counts[2]
    return VisibilityCounts(free, surface, occluded)


def _count_visibility_native(capture: Capture, points: np.ndarray, margin: DepthMargin, indices,
                             normals: np.ndarray | None = None, min_facing_cos: float = 0.0) -> VisibilityCounts:
    """:func:`count_visibility` of float32 points in the native module: the same float32 arithmetic
    (identical counts), one pass over the points with every frame, on all cores."""
    import fire3d_native

    frames = [capture.frames[i] for i in indices]
    for frame in frames:
        _require_posed_depth(frame)
    projections = [(f.K @ np.linalg.inv(f.T_world_cam)[:3]).astype(np.float32) for f in frames]
    depths = [np.asarray(f.depth, dtype=np.float32) for f in frames]
    free, surface, occluded = fire3d_native.count_visibility(
        points, depths, projections, margin.base, margin.per_m, margin.per_m2, normals=normals,
        camera_centres=np.array([f.T_world_cam[:3, 3] for f in frames], np.float64).reshape(-1, 3),
        min_facing_cos=min_facing_cos)
    return VisibilityCounts(free, surface, occluded)


# --------------------------------------------------------------------------- TSDF


@dataclass
class SurfaceMesh:
    """A triangle mesh in world coordinates."""

    vertices: np.ndarray
    """(V, 3) float64."""
    faces: np.ndarray
    """(F, 3) int32, counter-clockwise seen from the free (camera) side."""
    colors: np.ndarray
    """(V, 3) float32 in [0, 1]."""


def tsdf_mesh(
    capture: Capture,
    voxel_length: float = 0.02,
    sdf_trunc: float | None = None,
    depth_max: float = 6.0,
    frames: list[int] | None = None,
) -> SurfaceMesh:
    """Fuse the frames into a truncated signed distance volume (Open3D) and extract its mesh.

    ``sdf_trunc`` defaults to 4 voxels; depth beyond ``depth_max`` metres is not integrated.
    Open3D's legacy ``ScalableTSDFVolume``: its surface lies within a millimetre of the truth
    here, where the tensor ``VoxelBlockGrid`` (8× less CPU) sat 3–10 mm behind it.
    """
    import open3d as o3d

    sdf_trunc = 4 * voxel_length if sdf_trunc is None else sdf_trunc
    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel_length, sdf_trunc=sdf_trunc,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)
    indices = range(len(capture.frames)) if frames is None else frames
    for i in indices:
        frame = capture.frames[i]
        _require_posed_depth(frame)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(frame.rgb)),
            o3d.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32)),
            depth_scale=1.0, depth_trunc=depth_max, convert_rgb_to_intensity=False)
        K = frame.K
        intrinsic = o3d.camera.PinholeCameraIntrinsic(frame.width, frame.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        volume.integrate(rgbd, intrinsic, np.linalg.inv(frame.T_world_cam))
    mesh = volume.extract_triangle_mesh()
    return SurfaceMesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int32),
                       np.asarray(mesh.vertex_colors, dtype=np.float32))
