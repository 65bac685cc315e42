"""Levelling: rotate a capture whose up direction is unknown so +Z is up and the floor is z = 0.

Gravity comes from the floor: the large plane that the cameras stand above, roughly facing
the cameras' own up axis, and the lowest such plane (a table top also qualifies but lies
higher). Nothing stands below a floor: when a share of the points lies well below the lowest
such plane (chairs, the floor seen past a table's edge, in photos aimed down at a table), the
plane is a support surface, the floor itself was not found, and it is put one table height
below the surface. Only points that several frames saw count: stereo's flying pixels and a
frame with wrong depth scatter points below a floor too, each seen from one frame. Without any
such plane the mean camera up axis (−y of OpenCV cameras; people hold phones roughly upright)
is used and the lowest observed points are put at z = 0.
Yaw is left as it was: the rotation is the smallest one taking the estimated up to +Z.
"""

from dataclasses import dataclass, replace

import numpy as np

from backend.capture.observations import fuse_point_cloud
from backend.capture.types import Capture

TABLE_HEIGHT = 0.74
"""Metres from the floor to a table or desk top (EN 527 / ISO 5970 desks 0.72–0.76; dining tables 0.72–0.78)."""


@dataclass
class LevelingOptions:
    """How the floor is searched for."""

    voxel_size: float = 0.04
    """Metres; the cloud the planes are fitted to is downsampled to this."""
    stride: int = 4
    """Use every n-th pixel of each frame (planes need few points)."""
    plane_distance: float = 0.03
    """RANSAC inlier distance to a plane, metres."""
    max_planes: int = 8
    """Stop after extracting this many planes."""
    max_tilt_deg: float = 40.0
    """A floor normal lies within this angle of the mean camera up axis."""
    min_plane_fraction: float = 0.05
    """A floor candidate holds at least this fraction of the cloud's points; the lowest candidate wins."""
    cameras_above_fraction: float = 0.8
    """At least this fraction of camera centres lies above a floor candidate."""
    below_margin: float = 0.2
    """Points lower than this share of the cameras' median height above the lowest candidate count as lying
    below it (stereo noise around a floor stays within a few per cent)."""
    below_fraction: float = 0.001
    """When at least this share of the cloud lies below the lowest candidate, seen from ``below_min_views``
    frames, it is a support surface (a table top), not the floor (measured: 0.20 % for the kitchen photos aimed
    down at a table, 1.5 % counting single-view points too; none in the synthetic room video, whose 0.01 %
    single-view points below the floor come from 4 of its 60 frames)."""
    below_min_views: int = 2
    """Points below the lowest candidate count only where at least this many frames saw them (a voxel's
    ``view_count``): chairs or the floor past a table's edge are seen from several photos, flying stereo pixels
    or one frame's wrong depth from one."""
    support_height: float = TABLE_HEIGHT
    """Metres from the floor to a support surface taken for the lowest plane when the floor is out of sight
    (a table or desk top, 0.70–0.78 m). An RGB-only estimate is levelled at its working scale first, where the
    median depth is a room's 2 m, so the metre thresholds hold roughly there too."""


@dataclass
class FloorEstimate:
    """Where levelling found up, in the capture's current world frame."""

    up: np.ndarray
    """(3,) unit up vector."""
    height: float
    """Floor offset: floor points satisfy ``up · p == height``."""
    from_floor_plane: bool
    """False when no floor plane qualified (see ``surface``)."""
    surface: str = "floor"
    """What the floor height comes from: ``floor`` (a floor plane), ``table_top`` (the lowest large plane has
    points below it: a support surface, the floor assumed ``support_height`` below it) or ``lowest_points``
    (no plane: the mean camera up axis, and the lowest points seen taken for the floor)."""
    surface_height: float | None = None
    """With ``table_top``: the support surface's offset along ``up`` (its points satisfy ``up · p == it``)."""

    def in_metres(self, factor: float) -> "FloorEstimate":
        """This floor of a capture in arbitrary units once ``factor`` has scaled it to metres: the planes' offsets
        scale, but the floor stays one table height (a length in metres already) below a ``table_top``."""
        if self.surface_height is None:
            return replace(self, height=self.height * factor)
        surface = self.surface_height * factor
        return replace(self, height=surface - (self.surface_height - self.height), surface_height=surface)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite: half turn about any axis perpendicular to a.
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return 2 * np.outer(perp, perp) - np.eye(3)
    k = axis / s
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * Kx + (1 - c) * Kx @ Kx


def mean_camera_up(capture: Capture) -> np.ndarray:
    """Mean of the cameras' up axes (−y in OpenCV camera axes), unit length."""
    ups = np.stack([-f.T_world_cam[:3, 1] for f in capture.frames])
    mean = ups.sum(axis=0)
    norm = np.linalg.norm(mean)
    return mean / norm if norm > 1e-9 else ups[0] / np.linalg.norm(ups[0])


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (unit normal, offset) through points: n · p = offset."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2]
    return normal, float(normal @ centre)


REFITS = 20
"""A plane's inliers are refitted at most this many times (see :func:`ransac_plane`)..."""
REFIT_SETTLED_RAD = 1e-4
REFIT_SETTLED = 0.01
"""...or until a refit turns the plane by less than REFIT_SETTLED_RAD and moves it by less than this share of the
inlier distance."""


def ransac_plane(points: np.ndarray, distance: float, rng: np.random.Generator, hypotheses: int = 500,
                 sample: int = 4000) -> np.ndarray:
    """Indices of the points within ``distance`` of the best-supported plane: ``hypotheses`` planes through
    three random points, each scored on the same ``sample`` random points, the best refitted to its inliers
    until they stop changing.

    Seeded and in NumPy, so the result does not depend on the machine's thread count (Open3D's
    ``segment_plane`` does)."""
    n = len(points)
    triples = points[rng.integers(0, n, (hypotheses, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    valid = length > 1e-12
    normals = normals[valid] / length[valid, None]
    offsets = np.einsum("ij,ij->i", normals, triples[valid, 0])
    if len(normals) == 0:
        return np.zeros(0, np.int64)
    test = points[rng.integers(0, n, min(sample, n))]
    # Element-wise products rather than a BLAS product, whose rounding may follow its thread split.
    dist = sum(test[:, k, None] * normals[None, :, k] for k in range(3)) - offsets
    best = int(np.argmax(np.count_nonzero(np.abs(dist) < distance, axis=0)))  # the first of equals
    inliers = np.flatnonzero(np.abs((points * normals[best]).sum(axis=1) - offsets[best]) < distance)
    # Refit on all inliers and collect them again until the plane stays put: a single refit leaves it where the
    # best hypothesis tilted it (the room video's floor 0.4-1.2 degrees off, by the mapper's seed; a few refits
    # take both within 0.05 degrees of the truth).
    normal, offset = normals[best], offsets[best]
    for _ in range(REFITS):
        if len(inliers) < 3:
            break
        previous = normal, offset
        normal, offset = _fit_plane(points[inliers])
        if normal @ previous[0] < 0:
            normal, offset = -normal, -offset
        inliers = np.flatnonzero(np.abs((points * normal).sum(axis=1) - offset) < distance)
        if normal @ previous[0] > np.cos(REFIT_SETTLED_RAD) and abs(offset - previous[1]) < REFIT_SETTLED * distance:
            break
    return inliers


def estimate_floor(capture: Capture, options: LevelingOptions | None = None) -> FloorEstimate:
    """Find the floor plane of a posed RGB-D capture (see the module docstring)."""
    options = options or LevelingOptions()
    camera_up = mean_camera_up(capture)
    centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    fused = fuse_point_cloud(capture, voxel_size=options.voxel_size, stride=options.stride)
    cloud = fused.points
    cos_tilt = np.cos(np.radians(options.max_tilt_deg))
    min_points = max(int(options.min_plane_fraction * len(cloud)), 10)

    candidates = []
    remaining = cloud
    rng = np.random.default_rng(0)
    for _ in range(options.max_planes):
        if len(remaining) < max(min_points, 3):
            break
        inliers = ransac_plane(remaining, options.plane_distance, rng)
        if len(inliers) < min_points:
            break
        plane_points = remaining[inliers]
        remaining = np.delete(remaining, inliers, axis=0)
        normal, offset = _fit_plane(plane_points)
        above = centres @ normal - offset
        if np.mean(above > 0) < 0.5:
            normal, offset, above = -normal, -offset, -above
        if (normal @ camera_up >= cos_tilt and np.mean(above > options.plane_distance)
                >= options.cameras_above_fraction):
            # Height of the plane below the cameras along its own normal: the floor is lowest.
            depth_below = float(np.median(above))
            candidates.append((len(plane_points), depth_below, normal, offset))

    if candidates:
        # The lowest: a big table top can out-size the floor seen around it, but lies above it.
        _, depth_below, normal, offset = max(candidates, key=lambda c: c[1])
        below = cloud @ normal < offset - options.below_margin * depth_below
        seen_by_several = fused.view_count >= min(options.below_min_views, len(capture.frames))
        if np.mean(below & seen_by_several) < options.below_fraction:
            return FloorEstimate(normal, offset, True)
        # Things stand lower than this plane: it is a table top seen from above, the floor out of sight.
        return FloorEstimate(normal, offset - options.support_height, False, "table_top", offset)
    heights = cloud @ camera_up if len(cloud) else np.zeros(1)
    return FloorEstimate(camera_up, float(np.percentile(heights, 1)), False, "lowest_points")


def level_capture(capture: Capture, options: LevelingOptions | None = None,
                  floor: FloorEstimate | None = None) -> Capture:
    """A copy of ``capture`` rotated so +Z is up and translated so the floor is at z = 0.

    ``floor``: the capture's floor when it is already known (the RGB-only estimate finds it once, for its scale
    too); else it is estimated here. ``leveling_rotation`` and ``leveling_translation`` record the applied map
    from the source world (composed with any earlier one): ``p_level = R @ p_source + t``.
    """
    floor = floor or estimate_floor(capture, options)
    R = rotation_between(floor.up, np.array([0.0, 0.0, 1.0]))
    t = np.array([0.0, 0.0, -floor.height])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    frames = [replace(f, T_world_cam=T @ f.T_world_cam) for f in capture.frames]
    previous_R = np.asarray(capture.leveling_rotation, dtype=np.float64)
    previous_t = np.asarray(capture.leveling_translation, dtype=np.float64)
    return replace(capture, frames=frames, up=np.array([0.0, 0.0, 1.0]), leveling_rotation=R @ previous_R,
                   leveling_translation=R @ previous_t + t)
