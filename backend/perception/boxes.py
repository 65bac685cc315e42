"""Yaw-only boxes for point sets, their scores, and 3D non-maximum suppression."""

import cv2
import numpy as np

from backend.geometry import OBB


def footprint_frame(xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Yaw of the minimum-area rectangle around ``xy`` and the points in that rectangle's axes."""
    if len(xy) < 3:
        return 0.0, xy.copy()
    (_, _), (_, _), angle = cv2.minAreaRect(xy.astype(np.float32))
    yaw = np.deg2rad(angle)
    c, s = np.cos(yaw), np.sin(yaw)
    return float(yaw), xy @ np.array([[c, -s], [s, c]])


def quantiles(values: np.ndarray, qs: list[float]) -> np.ndarray:
    """``np.quantile(values, qs, axis=0)`` (linear method), bit for bit, by partial sorting: perception
    fits hundreds of candidate boxes, and np.quantile's per-call overhead was a third of its time."""
    values = np.asarray(values)
    if values.dtype != np.float64:
        return np.quantile(values, qs, axis=0)
    n = len(values)
    pos = [(n - 1) * q for q in qs]
    below = [int(np.floor(p)) for p in pos]
    above = [min(b + 1, n - 1) for b in below]
    part = np.partition(values, sorted(set(below + above)), axis=0)
    out = []
    for p, b, a in zip(pos, below, above):
        t = p - b
        lo, hi = part[b], part[a]
        diff = hi - lo
        out.append(hi - diff * (1 - t) if t >= 0.5 else lo + diff * t)  # numpy's _lerp
    return np.array(out)


def fit_yaw_box(points: np.ndarray, bottom_z: float | None = None, trim: float = 0.01) -> OBB:
    """Gravity-aligned box around ``points``: minimum-area footprint rectangle, extents from
    trimmed quantiles (robust to stray points), from ``bottom_z`` (the support) to the top."""
    xy = points[:, :2]
    # The rectangle's orientation comes from the core of the footprint, not from outliers.
    centre = np.median(xy, axis=0)
    r = np.linalg.norm(xy - centre, axis=1)
    core = xy[r <= quantiles(r, [1 - trim])[0]] if len(xy) > 20 else xy
    yaw, _ = footprint_frame(core)
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.array([[c, -s], [s, c]])
    local = xy @ axes
    lo, hi = quantiles(local, [trim, 1 - trim])
    z = points[:, 2]
    low_z, top = (float(v) for v in quantiles(z, [trim, 1 - trim / 2]))
    bottom = low_z if bottom_z is None else min(float(bottom_z), top - 1e-3)
    mid = axes @ ((lo + hi) / 2)
    extents = np.maximum([hi[0] - lo[0], hi[1] - lo[1], top - bottom], 1e-3)
    return OBB.from_yaw([mid[0], mid[1], (top + bottom) / 2], yaw, extents)


def thin_upright(box: OBB) -> bool:
    """True for a slab or a pole narrower than 8 cm and more than twice as tall as wide: it cannot stand
    on its own."""
    width = float(box.extents[:2].min())
    return bool(width < 0.08 and box.extents[2] > 2 * width)


def score_instance(n_points: int, box: OBB, mean_views: float, typical_views: float, held: bool = False,
                   floating: bool = False, item: bool = False) -> float:
    """Validity in [0, 1] from size (points), shape (a flat sheet is more likely a stray surface
    than an object), view coverage (how often the points were observed) and stability.

    ``held``: it rests on another object; ``floating``: nothing holds it and it hangs well above
    the floor. On the dev split a thin upright piece that nothing holds (a chair back cut from its
    seat, a lamp's pole, a leg) was never a real object, and a large floating piece rarely; a
    compact item resting on a surface is real even when the voxel grid leaves it few points, and so
    is an ``item`` (:func:`~backend.perception.support.small_item`) lying flat: a 24 × 8 × 6 cm box on a
    dev sparse shelf's board, 65 points, scored 0.31 as a non-compact piece.
    """
    compact = item or float(box.extents.min()) >= 0.3 * float(box.extents.max())
    size = 1.0 - np.exp(-n_points / (50.0 if held and compact else 150.0))
    thin = float(np.min(box.extents))
    shape = 1.0 if thin >= 0.04 else 0.4 + 15.0 * thin
    coverage = float(np.clip(mean_views / max(typical_views, 1e-9), 0.0, 1.0)) ** 0.5
    score = size * shape * (0.6 + 0.4 * coverage)
    if not held and thin_upright(box):
        score *= 0.3  # a thin upright slab or pole cannot stand on its own: a piece of something
    if floating and box.extents.max() > 0.25:
        score *= 0.5  # a seat or a board in mid-air lost what holds it; a small item sits on something unseen
    return float(np.clip(score, 0.0, 1.0))


def nms_3d(boxes: list[OBB], scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of the boxes kept, best first: a box overlapping a better one by more than
    ``iou_threshold`` 3D IoU is a duplicate."""
    from backend.box_iou import box_iou_3d

    order = np.argsort(-np.asarray(scores), kind="stable")
    kept: list[int] = []
    for i in order:
        if all(box_iou_3d(boxes[i], boxes[k]) <= iou_threshold for k in kept):
            kept.append(int(i))
    return np.array(kept, dtype=int)
