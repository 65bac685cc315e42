"""Room structure: floor, walls and ceiling found by iterative plane extraction.

A plane is structure only when it bounds the room: a floor has (almost) no points below it, a
ceiling none above, a wall none behind it. A table top or a cabinet front has points on both
sides, so it stays with the objects.
"""

from dataclasses import dataclass, field

import numpy as np

from backend.perception.config import PerceptionConfig

LEVELLED_FLOOR_TOLERANCE = 0.3
"""Metres: with the capture's own levelled floor given, a floor plane lies this close to it; a table top (0.74 m
up) seen from above, which an RGB-only photo set aimed at a table shows with nothing below it, is no floor."""
MIN_CEILING_HEIGHT = 2.0
"""A downward-facing bounding plane lower than this above the lowest points is no ceiling: rooms
are higher, and a sideways sweep that never looks up sees the top of a cabinet as the highest
surface with (almost) nothing above it."""


@dataclass
class Structure:
    mask: np.ndarray
    """(N,) bool: the point belongs to the background."""
    floor_z: float
    """Height of the floor (the lowest points' height when no floor plane was found)."""
    planes: list[tuple[str, np.ndarray]] = field(default_factory=list)
    """(``floor``/``ceiling``/``wall``, plane ``(a, b, c, d)`` with unit normal pointing into the room)."""
    widths: list[float] = field(default_factory=list)
    """Per plane: the half-thickness (m) of the slab of points assigned to it."""
    noise: float = 0.0
    """Robust spread (m) of the floor's points about its plane: the capture's depth + pose noise."""
    floor_unseen: bool = False
    """The floor is the capture's levelled one and no floor plane was found near it: no frame saw the floor,
    so none saw under anything either."""


def levelled_floor(capture) -> float | None:
    """The floor height an RGB-only estimate was levelled to (z = 0), or None for other captures.

    Its levelling already told the floor from a table top by what lies below each (it sees the single-view
    points under a table that fusion drops as noise), and put the floor one table height below the table
    when the floor was out of sight (``estimated.scale.floor == "table_top"``)."""
    estimated = getattr(capture, "estimated", None) or {}
    if "floor" not in estimated.get("scale", {}) or capture.up is None:
        return None
    return 0.0


def best_plane(points: np.ndarray, normals: np.ndarray, distance: float, rng: np.random.Generator,
               hypotheses: int = 96, sample: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Normal-guided RANSAC: each hypothesis is one point and its normal; inliers are near the
    plane and face the same way. Returns the plane ``(a, b, c, d)`` refitted to its inliers and
    the inlier indices."""
    seeds = rng.integers(0, len(points), hypotheses)
    n = normals[seeds]
    d = -np.einsum("ij,ij->i", n, points[seeds])
    test = rng.integers(0, len(points), sample)
    support = (np.abs(points[test] @ n.T + d) < distance) & (np.abs(normals[test] @ n.T) > 0.8)
    h = int(np.argmax(support.sum(axis=0)))
    plane = np.r_[n[h], d[h]]
    for _ in range(2):  # refit on all inliers, then collect them again
        inliers = np.nonzero((np.abs(points @ plane[:3] + plane[3]) < distance)
                             & (np.abs(normals @ plane[:3]) > 0.8))[0]
        if len(inliers) < 3:
            break
        centre = points[inliers].mean(axis=0)
        normal = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][2]
        plane = np.r_[normal, -normal @ centre]
    return plane, inliers


def covered_area(points: np.ndarray, normal: np.ndarray, cell: float = 0.1) -> float:
    """Area (m²) a plane's points cover, counted in ``cell``-sized squares so that sparse
    sampling (few frames, far walls) does not shrink it."""
    helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    cu = np.floor(points @ u / cell).astype(np.int64)
    cv = np.floor(points @ v / cell).astype(np.int64)
    occupied = np.zeros((cu.max() - cu.min() + 1, cv.max() - cv.min() + 1), bool)
    occupied[cu - cu.min(), cv - cv.min()] = True
    return float(occupied.sum()) * cell * cell


def _spread(dist: np.ndarray, normals: np.ndarray, plane: np.ndarray) -> float:
    """Robust spread (m) about ``plane`` of the points facing it within 15 cm (``dist``: every point's signed
    distance to it)."""
    near = dist[(np.abs(normals @ plane[:3]) > 0.7) & (np.abs(dist) < 0.15)]
    return 1.4826 * float(np.median(np.abs(near - np.median(near)))) if len(near) else 0.0


def find_structure(points: np.ndarray, normals: np.ndarray, config: PerceptionConfig,
                   floor_z: float | None = None) -> Structure:
    """``floor_z``: the floor height the capture gives (:func:`levelled_floor`); floor planes are then looked for
    only near it, and without one it is the floor. Without it the lowest bounding horizontal plane is."""
    n_points = len(points)
    mask = np.zeros(n_points, bool)
    if n_points < 3:
        return Structure(mask, float(points[:, 2].min()) if n_points else 0.0)
    rng = np.random.default_rng(0)
    thr = config.plane_distance
    min_inliers = 50
    outside_tol = config.structure_outside_fraction * n_points
    pool = np.arange(n_points)
    z_lo, z_hi = np.quantile(points[:, 2], [0.005, 0.995])
    planes: list[tuple[str, np.ndarray]] = []
    spreads: list[float] = []
    widths: list[float] = []
    support_spread = None  # of a bounding horizontal plane far from the capture's floor
    for _ in range(config.plane_max_planes):
        if len(pool) < min_inliers:
            break
        plane, inliers = best_plane(points[pool], normals[pool], thr, rng)
        area = covered_area(points[pool[inliers]], plane[:3]) if len(inliers) >= min_inliers else 0.0
        if area < config.plane_min_area:
            break
        dist = points @ plane[:3] + plane[3]
        if np.count_nonzero(dist < -2 * thr) > np.count_nonzero(dist > 2 * thr):
            plane, dist = -plane, -dist  # normal points to where the room is
        kind = None
        if np.count_nonzero(dist < -2 * thr) <= outside_tol:
            nz = plane[2]
            if nz > 0.95 and (floor_z is None or abs(-plane[3] - floor_z) < LEVELLED_FLOOR_TOLERANCE):
                kind = "floor"
            elif nz > 0.95 and support_spread is None:
                # Far above the capture's floor: a table top with its underside out of sight. Its spread
                # still measures the capture's depth noise, which a floor would have measured.
                support_spread = _spread(dist, normals, plane)
            elif nz < -0.95 and plane[3] - z_lo > MIN_CEILING_HEIGHT:
                kind = "ceiling"  # lower, it is a cabinet's top seen by cameras that never looked up
            elif abs(nz) < 0.2:
                kind = "wall"
        elif abs(plane[2]) < 0.2 and area >= config.wall_min_area:
            # A doorway or window lets points through, but a plane this large that rises from
            # the floor to the top of what was seen is still a wall.
            z = points[pool[inliers], 2]
            if z.min() < z_lo + 0.2 and z.max() > z_lo + 0.9 * (z_hi - z_lo):
                kind = "wall"
        if kind is None:
            pool = np.delete(pool, inliers)  # a table top or a cabinet side: not structure
            continue
        facing = np.abs(normals @ plane[:3]) > 0.7
        # Noisy depth and poses thicken a wall by several centimetres: widen its slab to match.
        spread = _spread(dist, normals, plane)
        width = float(np.clip(3 * spread, thr, 4 * thr))
        on_plane = (np.abs(dist) < width) & (facing | (np.abs(dist) < width / 2))
        if kind == "floor":
            on_plane |= dist < 0  # anything under the floor is noise or floor
        mask |= on_plane
        planes.append((kind, plane))
        spreads.append(spread)
        widths.append(width)
        pool = pool[~mask[pool]]
    floors = [(-p[3], w) for (k, p), w in zip(planes, spreads, strict=True) if k == "floor"]
    noise = float(min(floors)[1]) if floors else 0.0
    if floors:
        return Structure(mask, float(min(floors)[0]), planes, widths, noise)
    if floor_z is not None:
        return Structure(mask, float(floor_z), planes, widths, support_spread or 0.0, floor_unseen=True)
    return Structure(mask, float(np.quantile(points[:, 2], 0.005)), planes, widths, noise)


def on_structure(points: np.ndarray, structure: Structure, fraction: float = 0.9) -> bool:
    """True when nearly all ``points`` lie in the slab of one structural plane: a strip of wall
    or floor the plane search left over, not an object."""
    for (_, plane), width in zip(structure.planes, structure.widths, strict=True):
        if np.mean(np.abs(points @ plane[:3] + plane[3]) < 1.5 * width) >= fraction:
            return True
    return False


def against_wall(points: np.ndarray, structure: Structure, depth: float) -> bool:
    """True when ``points`` stand out less than ``depth`` from one wall over nearly all their extent:
    a window frame, a curtain, a radiator, a picture or a whiteboard; structure, not an object."""
    for (kind, plane), width in zip(structure.planes, structure.widths, strict=True):
        if kind != "wall":
            continue
        dist = points @ plane[:3] + plane[3]
        if np.quantile(dist, 0.95) < depth + width and np.quantile(dist, 0.05) > -2 * width:
            return True
    return False


def wall_like(points: np.ndarray, thickness: float, min_area: float = 1.0) -> bool:
    """True for a thin, tall vertical slab of at least ``min_area`` m² (a stretch of wall or a
    partition the plane search left out, a curtain): structure, not an object."""
    from backend.perception.boxes import fit_yaw_box

    extents = fit_yaw_box(points).extents
    return bool(extents[:2].min() < thickness and extents[2] > 1.0 and extents[:2].max() * extents[2] >= min_area)


def tall_and_narrow(points: np.ndarray, height: float = 1.2, depth: float = 0.2) -> bool:
    """True for a whole piece taller than ``height`` and thinner than ``depth`` one way: a curtain
    hanging in front of a window where no wall plane is found, a window or door frame's post, a
    pillar. Such a slab cannot stand on its own: it hangs or is built in, so it is structure.
    Furniture that tall is deeper (shelves, wardrobes) or wider at its foot (a floor lamp, a coat
    stand). (An area floor for slabs, 1.0 then 0.6 m², kept nothing on the dev split and let ICL's
    curtain through whenever it came out narrower.)"""
    from backend.perception.boxes import fit_yaw_box

    extents = fit_yaw_box(points).extents
    return bool(extents[2] > height and extents[:2].min() < depth)
