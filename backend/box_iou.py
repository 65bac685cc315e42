"""3D IoU of gravity-aligned (yaw-only) boxes: footprint polygon overlap × vertical overlap.

The footprint of a yaw box is a convex quadrilateral; the overlap of two is found by clipping one
against the other (Sutherland–Hodgman), which is exact for convex polygons.
"""

import numpy as np

from backend.geometry import OBB


def footprint(box: OBB) -> np.ndarray:
    """(4, 2) counter-clockwise XY corners of the box's footprint."""
    hx, hy = box.extents[0] / 2, box.extents[1] / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    axes = box.rotation[:2, :2]  # columns: box x and y axes in world XY
    return box.center[:2] + local @ axes.T


def polygon_area(poly: np.ndarray) -> float:
    """Signed shoelace area of an (N, 2) polygon (positive when counter-clockwise)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return float(0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two counter-clockwise convex polygons (Sutherland–Hodgman)."""
    out = subject
    for k in range(len(clip)):
        if len(out) == 0:
            break
        a, b = clip[k], clip[(k + 1) % len(clip)]
        edge = b - a
        # Inside = left of the directed edge a→b (>= 0 keeps touching points).
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])
        nxt = np.roll(out, -1, axis=0)
        side_nxt = np.roll(side, -1)
        pieces = []
        for p, q, sp, sq in zip(out, nxt, side, side_nxt, strict=True):
            if sp >= 0:
                pieces.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                pieces.append(p + t * (q - p))
        out = np.array(pieces).reshape(-1, 2)
    return out


def footprint_overlap(a: OBB, b: OBB) -> float:
    """Area (m²) shared by the footprints of two yaw boxes."""
    return abs(polygon_area(clip_convex(footprint(a), footprint(b))))


def intersection_volume(a: OBB, b: OBB) -> float:
    """Volume (m³) shared by two gravity-aligned boxes."""
    z_overlap = (min(a.center[2] + a.extents[2] / 2, b.center[2] + b.extents[2] / 2)
                 - max(a.center[2] - a.extents[2] / 2, b.center[2] - b.extents[2] / 2))
    if z_overlap <= 0:
        return 0.0
    reach = (np.hypot(a.extents[0], a.extents[1]) + np.hypot(b.extents[0], b.extents[1])) / 2
    if np.hypot(a.center[0] - b.center[0], a.center[1] - b.center[1]) >= reach:
        return 0.0  # footprints' bounding circles do not meet: nothing to clip (perception asks ~1000 pairs)
    return footprint_overlap(a, b) * z_overlap


def box_iou_3d(a: OBB, b: OBB) -> float:
    """Intersection over union of the volumes of two gravity-aligned boxes."""
    inter = intersection_volume(a, b)
    if inter <= 0:
        return 0.0
    union = a.volume + b.volume - inter
    return float(inter / union) if union > 0 else 0.0


def iou_matrix(preds: list[OBB], gts: list[OBB]) -> np.ndarray:
    """(P, G) pairwise 3D IoU; pairs whose bounding circles do not meet are skipped."""
    out = np.zeros((len(preds), len(gts)))
    if not preds or not gts:
        return out
    pc = np.array([p.center[:2] for p in preds])
    gc = np.array([g.center[:2] for g in gts])
    pr = np.array([np.linalg.norm(p.extents[:2]) / 2 for p in preds])
    gr = np.array([np.linalg.norm(g.extents[:2]) / 2 for g in gts])
    near = np.linalg.norm(pc[:, None] - gc[None], axis=-1) < pr[:, None] + gr[None]
    for i, j in zip(*np.nonzero(near), strict=True):
        out[i, j] = box_iou_3d(preds[i], gts[j])
    return out
