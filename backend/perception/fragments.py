"""Rejoin what the crease cut and the part rules left of one object, on a region-adjacency graph.

The concave-crease cut severs an object at its own joints (a ShapeNet chair's slats from its
frame, a swivel chair's five-star base from its hub, a bar stool's foot disc from its pole).
Physics tells the pieces apart from separate objects: a separate object is **stable on its own**
— it stands on the floor with a real footprint, or rests on an upward-facing surface of what
holds it. A piece that floats (touching others only at its side), a narrow or flat sliver on the
floor leaning on something, or a piece lying inside a bigger neighbour's box cannot be an object
of its own, so it joins the neighbour it shares the longest contact with. Two touching boxes and a
box stacked on a box are each stable, so they stay apart.
"""

import numpy as np
from scipy.spatial import cKDTree

from backend.box_iou import footprint_overlap
from backend.perception.boxes import fit_yaw_box
from backend.perception.config import PerceptionConfig
from backend.perception.segmentation import neighbour_edges
from backend.perception.support import board_on_unseen_legs, covered, small_item, solid_item


def contact_counts(labels: np.ndarray, edges: np.ndarray, n: int) -> np.ndarray:
    """(n, n) matrix: how many points of segment a have a neighbour in segment b (the contact length)."""
    a, b = labels[edges[:, 0]], labels[edges[:, 1]]
    cross = (a != b) & (a >= 0) & (b >= 0)
    i, j = edges[cross, 0], edges[cross, 1]
    la, lb = labels[i], labels[j]
    pairs = np.unique(np.r_[i * n + lb, j * n + la])  # (point, other segment) once each
    point, other = pairs // n, pairs % n
    counts = np.zeros((n, n), np.int64)
    np.add.at(counts, (labels[point], other), 1)
    return counts


def _feet(points: np.ndarray, foot: float) -> np.ndarray:
    """A piece's lowest points: within ``foot`` of its bottom (its 2 % height quantile)."""
    z = points[:, 2]
    return points[z < np.quantile(z, 0.02) + foot]


def _feet_spread(feet: np.ndarray, box) -> np.ndarray:
    """How far ``feet`` reach along each side of ``box``'s footprint, as a share of that side."""
    return np.ptp(box.to_local(feet)[:, :2], axis=0) / np.maximum(box.extents[:2], 1e-9)


def on_a_stalk(points: np.ndarray, box, foot: float = 0.05) -> bool:
    """True when a piece's lowest points (within ``foot`` of its bottom) reach along less than 40 %
    of both sides of its footprint: it is held up by a stalk, as a plant's foliage by its stems in the
    pot. What rests on a surface of its own (a mug, a box on a box) stands on its whole underside."""
    return bool(np.all(_feet_spread(_feet(points, foot), box) < 0.4))


def its_pot(holder, points: np.ndarray, box, foot: float = 0.05, rim: float = 0.01) -> bool:
    """True when ``holder`` can be the pot of what stands on a stalk (``points`` in ``box``): its
    footprint is at most twice the area of that piece's, and the stalk goes into it, its foot lower
    than the holder's top by more than ``rim``. A table under a lamp or a potted plant is many times
    the footprint of what stands on it; a lamp's or a globe's foot stands on a nightstand's top, in
    nothing."""
    if holder.extents[0] * holder.extents[1] > 2.0 * box.extents[0] * box.extents[1]:
        return False
    top = holder.center[2] + holder.extents[2] / 2
    return bool(np.median(_feet(points, foot)[:, 2]) < top - rim)


def stands_alone(points: np.ndarray, box, margin: float, foot: float = 0.05) -> bool:
    """True when a piece on the floor (``points``, in ``box``) stands on its own feet, its lowest
    points (within ``foot`` of its bottom): they reach along at least half of one side of its
    footprint, or its footprint's centre lies within ``margin`` of their convex hull. A box seen from
    the front (its feet along its front edge), a bag or a chair on its four legs stands; a corner of a
    seat on one leg, cut from the rest of its chair, does not. The footprint's centre, not the points'
    mean: a leg is sampled all round and would pull the mean over itself."""
    from scipy.spatial import ConvexHull, QhullError

    feet = _feet(points, foot)
    if np.any(_feet_spread(feet, box) >= 0.5):
        return True
    centre = box.center[:2]
    feet = feet[:, :2]
    if np.min(np.linalg.norm(feet - centre, axis=1)) <= margin:
        return True
    try:
        hull = ConvexHull(feet)
    except (QhullError, ValueError):  # fewer than three feet, or all in a line
        return False
    return bool(np.max(hull.equations[:, :2] @ centre + hull.equations[:, 2]) <= margin)


def _resting(points: np.ndarray, labels: np.ndarray, index: np.ndarray, box, up: np.ndarray, up_tree: cKDTree,
             radius: float, cap: float, drop: float) -> int | None:
    """The segment whose upward-facing surface the bottom of segment ``index`` rests on, or None.

    ``up`` indexes the upward-facing points, ``up_tree`` holds their x, y. The surface may lie up to
    ``drop`` below the segment's bottom (the crease cut leaves an item's foot with its table), under
    its footprint or around it on several sides (a table top round a mug's foot); an upward surface
    on one side only (a seat cushion beside a sofa's arm, a seat in front of its back) does not hold it."""
    z = points[index, 2]
    bottom = np.quantile(z, 0.02)
    ends = index[z < bottom + cap]
    if len(ends) == 0 or len(up) == 0:
        return None
    near = up[np.unique(np.concatenate(up_tree.query_ball_point(points[ends, :2], radius)).astype(int))]
    own = labels[index[0]]
    near = near[(labels[near] != own) & (labels[near] >= 0) & (points[near, 2] < bottom + cap)
                & (points[near, 2] > bottom - drop)]
    if len(near) < 5:
        return None
    other, count = np.unique(labels[near], return_counts=True)
    holder = int(other[np.argmax(count)])
    near = near[labels[near] == holder]
    offset = points[near, :2] - box.center[:2]
    sectors = np.unique(np.floor((np.arctan2(offset[:, 1], offset[:, 0]) + np.pi) / (np.pi / 4)).astype(int) % 8)
    under = box.contains(np.c_[points[near, :2], np.full(len(near), box.center[2])])
    # A compact piece (a box, a mug) may stand near its holder's edge, with surface on few sides; a
    # slab rising from a surface on one side only is a chair's back, not an item.
    compact = box.extents[:2].min() >= 0.35 * box.extents[:2].max()
    return holder if len(sectors) >= (3 if compact else 5) or np.count_nonzero(under) >= 5 else None


def _beside(big, small, margin: float) -> bool:
    """True when box ``small``'s centre lies within box ``big``'s footprint and ``big`` rises past
    the middle of ``small``'s height: ``small`` is within ``big``'s outline, not above it."""
    centre = np.r_[small.center[:2], big.center[2]][None]
    return bool(big.contains(centre, margin=margin)[0] and big.center[2] + big.extents[2] / 2 > small.center[2])


def _holds_up(lower, upper, gap: float) -> bool:
    """True when box ``lower`` ends at most ``gap`` under box ``upper``, their footprints share
    a centre (either's centre lies inside the other's footprint), unless ``upper`` is a thin
    upright panel much wider than ``lower`` (a picture on the wall over a side table; a chair
    back over its seat is about as wide as the seat)."""
    panel = upper.extents[:2].min() < 0.1 and upper.extents[2] > 2 * upper.extents[:2].min()
    if panel and upper.extents[:2].max() > 1.5 * lower.extents[:2].max():
        return False
    lower_top = lower.center[2] + lower.extents[2] / 2
    upper_bottom = upper.center[2] - upper.extents[2] / 2
    if not (upper_bottom - gap <= lower_top <= upper_bottom + 0.05):
        return False
    a = np.r_[upper.center[:2], lower.center[2]][None]
    b = np.r_[lower.center[:2], upper.center[2]][None]
    if lower.contains(a)[0] or upper.contains(b)[0]:
        return True
    # A chair back cut from its seat stands on the seat's rear edge, its centre just behind it, a few
    # centimetres up; a screen hung 25 cm over its stand, its centre as near, stays apart.
    return bool(panel and lower_top >= upper_bottom - 0.05 and lower.contains(a, margin=0.1)[0])


def same_footprint(upper, lower, share: float = 0.8) -> bool:
    """True when boxes ``upper`` and ``lower`` cover the same footprint: each shares at least
    ``share`` of its footprint area with the other (a shelf's tier over the tier below it)."""
    overlap = footprint_overlap(upper, lower)
    return bool(overlap >= share * upper.extents[0] * upper.extents[1]
                and overlap >= share * lower.extents[0] * lower.extents[1])


def _decide(points, labels, edges, up, up_tree, floor_z, drop, config,
            floor_unseen: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One pass over the graph: per segment the segment it joins (itself when it stays) and whether
    it rests inside its holder's box. ``labels`` must be 0..n-1."""
    radius = config.neighbour_radius_voxels * config.voxel_size
    cap = 1.5 * config.voxel_size
    n = int(labels.max(initial=-1)) + 1
    members = [np.nonzero(labels == k)[0] for k in range(n)]
    sizes = np.array([len(m) for m in members])
    boxes = [fit_yaw_box(points[m], trim=config.box_trim_quantile) for m in members]
    contact = contact_counts(labels, edges, n)
    target = np.arange(n)
    inside_holder = np.zeros(n, bool)
    rests_on = np.full(n, -1)
    for a in np.argsort(sizes):
        box = boxes[a]
        bottom = box.center[2] - box.extents[2] / 2
        height, width = box.extents[2], float(box.extents[:2].min())
        grounded = bottom - floor_z < 2 * config.support_tolerance
        if floor_unseen and board_on_unseen_legs(height, width, bottom - floor_z):
            grounded = True  # a table top whose legs no frame saw: it holds, not hangs
        # What rests on this piece (a mug on a table top) cannot hold it up: a table top whose legs went
        # unseen would otherwise hang off its own mug. Smaller pieces come first, so their holders are known.
        touching = np.nonzero((contact[a] > 0) & (rests_on != a))[0]
        if len(touching) == 0:
            if not grounded:  # floats free: what holds it up (a seat's gas lift) went unseen
                below = [b for b in range(n) if b != a and _holds_up(boxes[b], box, config.max_hidden_gap)]
                around = [b for b in range(n) if sizes[b] > sizes[a] and _beside(boxes[b], box, config.voxel_size)]
                if below or around:  # or it floats within a bigger piece's outline (a sofa's back cushion)
                    target[a] = max(below or around, key=lambda b: sizes[b])
            continue
        holder = None if grounded else _resting(points, labels, members[a], box, up, up_tree, radius, cap, drop)
        best = int(touching[np.argmax(contact[a, touching])])
        inside = [int(b) for b in touching if sizes[b] > sizes[a]
                  and np.mean(boxes[b].contains(points[members[a]], margin=config.voxel_size)) > 0.7]
        piece = points[members[a]]
        if holder is not None and on_a_stalk(piece, box) and its_pot(boxes[holder], piece, box):
            target[a] = holder  # rests on its stalk: a plant's foliage on its stems, in its pot
            continue
        if holder is not None and same_footprint(box, boxes[holder]) and not solid_item(
                box, sizes[a], config.voxel_size) and not solid_item(boxes[holder], sizes[holder], config.voxel_size):
            target[a] = holder  # an open tier on an open tier below, flush with it: a shelf's compartments
            # (a laptop or a flat box on a box of its footprint stays an item: the box under it is solid)
            continue
        if holder is not None:
            rests_on[a] = holder
            inside_holder[a] = holder in inside and not (solid_item(box, sizes[a], config.voxel_size)
                                                          or small_item(box, sizes[a], config.voxel_size))
            continue  # rests on something: an object of its own (an item, a stacked box)
        # An item on a shelf's bottom board (the floor plane takes the board) stands inside the
        # shelf's box, but on its own: solid, with nothing right over it.
        free_standing = grounded and solid_item(box, sizes[a], config.voxel_size) and not covered(
            points, labels, members[a], box, radius)
        if inside and free_standing:
            continue
        if inside:
            target[a] = max(inside, key=lambda b: contact[a, b])  # a piece inside a bigger neighbour's box
        elif not grounded:
            target[a] = best  # floats: hangs off what it touches
        elif ((width <= config.thin_part or height < config.base_height) and sizes[best] > sizes[a]
              and not solid_item(box, sizes[a], config.voxel_size)):
            target[a] = best  # a sliver on the floor: a castor, a star arm, a foot disc; not a mug by a mug
        elif sizes[best] > sizes[a] and not stands_alone(points[members[a]], box, 2 * config.voxel_size):
            target[a] = best  # its weight is not over its feet: a corner of a seat on one leg
    return target, inside_holder


def merge_fragments(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, floor_z: float,
                    clearance: float, config: PerceptionConfig,
                    floor_unseen: bool = False, edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Labels (0..n-1, −1 none) with unstable pieces joined to their neighbours, and per point a
    fragment flag: True on segments resting inside the box of what holds them (a cushion on a
    sofa's base, an item on a shelf board: either may be part of its holder), which scoring turns
    into a low confidence. ``clearance`` is how far above its holder's surface an item's segment
    may start (:func:`backend.perception.support.split_items_off_surfaces` leaves the foot below it).
    ``floor_unseen``: no frame saw the floor (:attr:`backend.perception.structure.Structure.floor_unseen`);
    ``edges``: the points' neighbour graph, when the caller has it (the segmentation's)."""
    drop = clearance + 1.5 * config.voxel_size
    labels = labels.copy()
    if edges is None:
        edges = neighbour_edges(points, config.neighbour_radius_voxels * config.voxel_size)
    up = np.nonzero(normals[:, 2] > 0.8)[0]
    up_tree = cKDTree(points[up, :2])
    for _ in range(5):
        kept = labels >= 0
        _, labels[kept] = np.unique(labels[kept], return_inverse=True)
        target, inside_holder = _decide(points, labels, edges, up, up_tree, floor_z, drop, config, floor_unseen)
        if np.all(target == np.arange(len(target))):
            break
        for k in range(len(target)):  # follow chains (a slat joins a frame that joins the seat)
            root, seen = k, set()
            while target[root] != root and root not in seen:
                seen.add(root)
                root = target[root]
            target[k] = root
        labels = np.where(kept, target[np.maximum(labels, 0)], -1)
    else:
        kept = labels >= 0
        _, labels[kept] = np.unique(labels[kept], return_inverse=True)
        inside_holder = _decide(points, labels, edges, up, up_tree, floor_z, drop, config, floor_unseen)[1]
    fragment = np.zeros(len(labels), bool)
    fragment[kept] = inside_holder[labels[kept]]
    return labels, fragment
