"""Support reasoning: what each segment rests on, and which parts belong together.

The concavity test cuts some objects at their own joints: legs under a table top or a chair
seat, a chair back rising from the seat's edge, a plinth under a cabinet. Those parts are
rejoined by how they touch (see :func:`merge_parts`); an item standing on a table is not
narrow-at-the-edge nor under anything, so it stays separate and rests on the table.
"""

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix

from backend.box_iou import footprint_overlap
from backend.geometry import OBB
from backend.perception.boxes import fit_yaw_box
from backend.perception.config import PerceptionConfig

HIDDEN_UNDERSIDE = 0.25
"""An unsupported part whose bottom is lower than this above the floor stands on it (its underside
went unseen); higher, it hangs or floats."""


@dataclass
class Part:
    """Summary of one segment for support reasoning."""

    index: np.ndarray
    bottom: float
    top: float
    centre: np.ndarray
    box_xy: tuple[np.ndarray, np.ndarray, np.ndarray]
    """Footprint rectangle: (centre (2,), axes (2, 2) columns, half extents (2,))."""
    box: OBB
    """Its yaw box (:func:`fit_yaw_box` of its points, no support)."""

    @property
    def width(self) -> float:
        return float(2 * self.box_xy[2].min())


def _part(index: np.ndarray, points: np.ndarray, trim: float) -> Part:
    p = points[index]
    box = fit_yaw_box(p, trim=trim)
    z = p[:, 2]
    return Part(index, float(np.quantile(z, trim)), float(np.quantile(z, 1 - trim)),
                np.median(p[:, :2], axis=0), (box.center[:2], box.rotation[:2, :2], box.extents[:2] / 2), box)


def _inside_depth(xy: np.ndarray, part: Part) -> np.ndarray:
    """Signed distance of ``xy`` inside ``part``'s footprint rectangle (negative = outside)."""
    centre, axes, half = part.box_xy
    local = np.abs((xy - centre) @ axes)
    return np.min(half - local, axis=-1)


def _touching_below(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, parts: dict[int, Part],
                    radius: float, cap: float) -> dict[int, tuple[int, float, float]]:
    """For each part, the other part its bottom end touches most, the median height of the
    touched points and how much they face up (median normal z: 1 for a table top under a mug,
    0 for the side of a chair back a seat hangs from)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    out: dict[int, tuple[int, float]] = {}
    for a, pa in parts.items():
        z = points[pa.index, 2]
        ends = pa.index[z < pa.bottom + cap]
        near = np.unique(np.concatenate(tree.query_ball_point(points[ends], radius)).astype(int)) \
            if len(ends) else np.zeros(0, int)
        near = near[labels[near] != a]
        near = near[labels[near] >= 0]
        if len(near) == 0:
            continue
        other, count = np.unique(labels[near], return_counts=True)
        b = int(other[np.argmax(count)])
        touched = near[labels[near] == b]
        out[a] = (b, float(np.median(points[touched, 2])), float(np.median(normals[touched, 2])))
    return out


def _held_up(points: np.ndarray, labels: np.ndarray, parts: dict[int, Part], reach: float,
             gap: float) -> dict[int, tuple[int, float]]:
    """For each part, the other part found right above its top (within ``reach`` horizontally of
    its centre and ``gap`` above its top) and the lowest height of it there. A leg's top meets the
    underside of its table, which cameras above rarely see, so this looks up, not for contact."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points[:, :2])
    out: dict[int, tuple[int, float]] = {}
    for a, pa in parts.items():
        near = np.asarray(tree.query_ball_point(pa.centre, reach), dtype=int)
        z = points[near, 2]
        near = near[(labels[near] != a) & (labels[near] >= 0) & (z > pa.top - gap / 4) & (z < pa.top + gap)]
        if len(near) == 0:
            continue
        other, count = np.unique(labels[near], return_counts=True)
        b = int(other[np.argmax(count)])
        out[a] = (b, float(points[near[labels[near] == b], 2].min()))
    return out


def _reaches_under(points: np.ndarray, holder: Part, part: Part, tol: float) -> bool:
    """True when ``holder`` has points under ``part``'s footprint (legs under a seat), so it holds
    the part up rather than just touching it from the side."""
    p = points[holder.index]
    below = p[p[:, 2] < part.bottom - tol]
    return bool(len(below)) and int(np.count_nonzero(_inside_depth(below[:, :2], part) > 0)) >= 5


def solid_item(box, n_points: int, voxel: float) -> bool:
    """True for a box-like or round item that stands on its own (a mug, a box): a squarish footprint
    wider than a leg, neither a flat plate nor a post (a pair of stool legs), and at least as much
    surface as footprint (its top and sides; a splayed leg cluster or a star base covers its
    footprint sparsely, a star-base arm is long and narrow)."""
    footprint = np.sort(box.extents[:2])
    return bool(footprint[0] > 0.06 and footprint[0] >= 0.5 * footprint[1]
                and 0.3 * footprint[1] <= box.extents[2] <= 2 * footprint[1]
                and n_points * voxel * voxel >= footprint[0] * footprint[1])


def covered(points: np.ndarray, labels: np.ndarray, index: np.ndarray, box, gap: float) -> bool:
    """True when another segment lies right over the top of segment ``index`` (a desk top over
    its drawer pedestal, a seat over its legs): it is a part under something, not a free item."""
    top = box.center[2] + box.extents[2] / 2
    band = (points[:, 2] > top - gap / 2) & (points[:, 2] < top + gap)
    near = np.nonzero(band & (labels != labels[index[0]]) & (labels >= 0))[0]
    if len(near) == 0:
        return False
    over = box.contains(np.c_[points[near, :2], np.full(len(near), box.center[2])], margin=-0.02)
    return int(np.count_nonzero(over)) >= 5


def _free_standing(points: np.ndarray, labels: np.ndarray, part: Part, floor_z: float,
                   config: PerceptionConfig) -> bool:
    """True for a solid item standing on the floor with nothing right over it: an item on a
    shelf's bottom board (which the floor plane takes), not a piece of the shelf around it."""
    if part.bottom - floor_z > 2 * config.support_tolerance:
        return False
    box = fit_yaw_box(points[part.index], trim=config.box_trim_quantile)
    return solid_item(box, len(part.index), config.voxel_size) and not covered(
        points, labels, part.index, box, config.neighbour_radius_voxels * config.voxel_size)


def small_item(box, n_points: int, voxel: float) -> bool:
    """True for an item under 30 cm across, which a shelf's board can hold: wider than a leg, taller
    than a plate, with at least as much surface as footprint, squarish or lying flat. Unlike a
    :func:`solid_item` it may be flat and long (a 24 × 8 × 6 cm box: on the dev split three such boxes
    on shelf boards were scored as pieces of their shelves), but not a long upright slab (a chair's arm
    or back rail, 26 × 8 × 21 cm); a larger piece inside a shelf's box is a compartment of it, inside a
    sofa's a cushion."""
    footprint = np.sort(box.extents[:2])
    height = box.extents[2]
    return bool(footprint[1] <= 0.3 and footprint[0] > 0.06 and 0.04 <= height <= 2 * footprint[1]
                and (footprint[0] >= 0.5 * footprint[1] or height <= footprint[0])
                and n_points * voxel * voxel >= footprint[0] * footprint[1])


BOTTOM_BOARD_CONTACT = 0.2
"""Share of an item's points within touching reach of the taller object around it above which it is a
piece of that object, not an item on its bottom board (see :func:`on_bottom_board`)."""


def on_bottom_board(k: int, boxes: list, members: list[np.ndarray], points: np.ndarray, voxel: float,
                    reach: float) -> bool:
    """True when ``boxes[k]`` (of the points ``members[k]``) is a :func:`small_item` standing inside a
    taller neighbour's box, clear of it (at most ``BOTTOM_BOARD_CONTACT`` of its points within ``reach``
    of that neighbour's): an item on a shelf's bottom board, which the floor plane takes, so it rests on
    the shelf as an item on a higher board does. On the dev split the items on shelves' bottom boards had
    at most 7 % of their points so near their shelf; two blocks inside a chair's box, the feet of its legs
    (a reviewer's find), 35 %."""
    from scipy.spatial import cKDTree

    box = boxes[k]
    if not small_item(box, len(members[k]), voxel):
        return False
    part = points[members[k]]
    for j, other in enumerate(boxes):
        if (j != k and other.extents[2] > 2 * box.extents[2] and other.volume > 4 * box.volume
                and other.contains(box.center[None])[0]):
            near = np.isfinite(cKDTree(points[members[j]]).query(part, distance_upper_bound=reach)[0])
            if np.mean(near) <= BOTTOM_BOARD_CONTACT:
                return True
    return False


def merge_parts(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, floor_z: float,
                config: PerceptionConfig) -> np.ndarray:
    """Relabel so that parts of one object cut apart at concave joints come back together.

    - a leg: a narrow part whose top end touches something above it, over whose footprint it
      stands (table and chair legs, a lamp's pole under its shade);
    - a back: a narrow, tall part rising from the edge of what its bottom end touches (a chair back);
    - a base: a low part on the floor under what stands on it (a cabinet plinth, a lamp's foot).
    An item standing on a table is neither narrow-at-the-edge nor under anything, so it stays apart.
    """
    tol = config.support_tolerance
    labels = labels.copy()
    radius = config.neighbour_radius_voxels * config.voxel_size
    cap = 1.5 * config.voxel_size
    for _ in range(3):
        ids = np.unique(labels[labels >= 0])
        parts = {int(k): _part(np.nonzero(labels == k)[0], points, config.box_trim_quantile) for k in ids}
        above = _held_up(points, labels, parts, config.thin_part, config.thin_part)
        below = _touching_below(points, normals, labels, parts, radius, cap)
        target = {k: k for k in parts}
        for a, pa in parts.items():
            narrow = pa.width <= config.thin_part
            # Standing on an upward surface of the part over it, with a clear gap under that: an item
            # between two boards of a shelf, not a leg under its table top (a leg's foot is on the floor
            # or a base of its own) nor a piece of an armchair's side (it touches the arm over it).
            boxed_in = (a in above and a in below and below[a][0] == above[a][0] and below[a][2] > 0.8
                        and above[a][1] > pa.top + cap)
            if a in above and narrow and not boxed_in:
                b, z = above[a]
                if _inside_depth(pa.centre, parts[b]) > -tol and parts[b].width > pa.width:
                    target[a] = b
                    continue
            if a in below:
                b, z, facing_up = below[a]
                pb = parts[b]
                depth = _inside_depth(pa.centre, pb)
                resting = facing_up > 0.8  # stands on an upward surface of b: an item, not a part
                if (narrow and pa.top - pa.bottom > 2 * config.thin_part and z < pa.bottom + tol
                        and -tol < depth < config.thin_part and pb.width > pa.width):
                    target[a] = b  # a back rising from the seat's edge
                elif (pb.top - pb.bottom < config.base_height and pb.bottom - floor_z < tol
                      and depth > -tol and target[b] == b):
                    target[b] = a  # the base of what stands on it
                elif (z < pa.bottom + tol and not resting and pa.bottom - floor_z > tol
                      and len(pa.index) < len(pb.index)
                      and (pb.width <= config.thin_part or _reaches_under(points, pb, pa, tol))):
                    target[a] = b  # hangs off the side of what holds it up: a seat on its back and legs
                elif (pa.bottom > pb.bottom - tol and pa.top < pb.top + tol and depth > -tol and not resting
                      and len(pa.index) < len(pb.index) and not _free_standing(points, labels, pa, floor_z, config)):
                    target[a] = b  # a fragment inside another part's box
        if all(k == v for k, v in target.items()):
            break
        for k in target:  # follow chains (a leg joins a seat that joins a base)
            root, seen = k, set()
            while target[root] != root and root not in seen:
                seen.add(root)
                root = target[root]
            target[k] = root
        lookup = np.arange(labels.max() + 1)
        for k, v in target.items():
            lookup[k] = v
        labels = np.where(labels >= 0, lookup[np.maximum(labels, 0)], -1)
    _, labels[labels >= 0] = np.unique(labels[labels >= 0], return_inverse=True)
    return labels


def board_on_unseen_legs(thickness: float, width: float, height_above_floor: float) -> bool:
    """True for a horizontal board (``width``: its footprint's narrower side) at table height: with
    nothing under it, a table top whose legs no camera saw (or the floor plane took), so it stands
    on the floor. A board on a wall is wall structure, and a shelf board is a piece of its shelf,
    before this is asked."""
    return bool(thickness < 0.2 * width and width > 0.3 and height_above_floor < 1.0)


LEGLESS_MIN_WIDTH = 0.35
"""Narrow side (m) from which a piece that nothing holds, below a metre, stands on legs no frame gave."""


def _unseen_legs(part: Part, floor_z: float) -> bool:
    """True for a piece that nothing holds, under a metre tall and low enough to stand (its bottom under
    a metre up): a thin board at table height (:func:`board_on_unseen_legs`), or a piece wider than
    ``LEGLESS_MIN_WIDTH`` — a seat, an armchair's body, a thick table top whose legs a scan eroded or
    fused into the floor. The dev split holds no wall-mounted objects; on its scan tier such pieces hung
    at 0.3–0.6 m, boxed from their own bottom (a table top, 0.24 IoU) and scored as hanging."""
    height = part.top - part.bottom
    return board_on_unseen_legs(height, part.width, part.bottom - floor_z) or (
        part.width >= LEGLESS_MIN_WIDTH and height <= 1.0 and part.bottom - floor_z < 1.0)


def _over_another(part: Part, parts: list[Part], tol: float, share: float = 0.5) -> bool:
    """True when another piece, all of it below ``part``, covers at least ``share`` of its footprint (a
    side table under a lamp's shade whose stem no frame gave): ``part`` does not stand on the floor
    there. A chair tucked under a table covers a small share of the table's footprint."""
    area = part.box.extents[0] * part.box.extents[1]
    return any(other is not part and other.top <= part.bottom + tol
               and footprint_overlap(part.box, other.box) >= share * area for other in parts)


def find_supports(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, floor_z: float,
                  config: PerceptionConfig) -> tuple[list[int | None], list[float]]:
    """Per segment: the segment it rests on (None = the floor or nothing) and the height its box
    reaches down to. What holds a segment either lies wholly below its bottom (a table under a mug)
    or, taller than it, has an upward-facing surface at the foot of a :func:`small_item` (a shelf's
    board under a mug: the shelf's sides rise past the mug; a larger piece there, a compartment of
    the shelf or a sofa's cushion, may be a piece of it)."""
    tol = config.support_tolerance
    ids = np.unique(labels[labels >= 0])
    parts = [_part(np.nonzero(labels == k)[0], points, config.box_trim_quantile) for k in ids]
    supports: list[int | None] = []
    bottoms: list[float] = []
    for a, pa in enumerate(parts):
        if pa.bottom - floor_z < 2 * tol:
            supports.append(None)
            bottoms.append(floor_z)
            continue
        best, best_top = None, -np.inf
        item = small_item(pa.box, len(pa.index), config.voxel_size)
        for b, pb in enumerate(parts):
            gap = (np.linalg.norm(pa.box_xy[0] - pb.box_xy[0])
                   - np.linalg.norm(pa.box_xy[2]) - np.linalg.norm(pb.box_xy[2]))
            if b == a or pb.bottom > pa.bottom + tol or gap > 2 * tol:  # starts above it, or too far away
                continue
            near = pb.index[(points[pb.index, 2] > pa.bottom - 2 * tol) & (points[pb.index, 2] < pa.bottom + tol)]
            if pb.top <= pa.bottom + tol:
                if pb.top >= best_top and len(near) and (_inside_depth(points[near, :2], pa) > -2 * tol).any():
                    best, best_top = b, pb.top
                continue
            if not item:
                continue
            board = near[(normals[near, 2] > 0.8) & (points[near, 2] < pa.bottom + tol / 2)]
            board = board[_inside_depth(points[board, :2], pa) > -tol]  # round its foot: it hides the board under it
            if len(board) >= 5 and np.median(points[board, 2]) >= best_top:
                best, best_top = b, float(np.median(points[board, 2]))
        if best is not None:
            supports.append(best)
            bottoms.append(pa.bottom)
        elif pa.bottom - floor_z < HIDDEN_UNDERSIDE or (
                _unseen_legs(pa, floor_z) and not _over_another(pa, parts, tol)):
            supports.append(None)  # its underside is hidden; it stands on the floor
            bottoms.append(floor_z)
        else:
            supports.append(None)  # wall-mounted or hanging: keep its own bottom
            bottoms.append(pa.bottom)
    return supports, bottoms


def split_items_off_surfaces(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, clearance: float,
                             config: PerceptionConfig) -> np.ndarray:
    """Cut what stands on a segment's top surface (a table top, a box lid) off that segment.

    Noise blurs the crease between a mug and its table, so the two can come out as one
    segment. The highest large upward-facing surface of a segment is found from its normals;
    connected groups of points more than ``clearance`` above it and well inside its footprint
    become segments of their own. Parts at its edge (a chair's back) stay.
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from backend.perception.segmentation import neighbour_edges

    labels = labels.copy()
    cell = config.voxel_size
    next_label = int(labels.max(initial=-1)) + 1
    for k in range(next_label):
        index = np.nonzero(labels == k)[0]
        up = index[normals[index, 2] > 0.9]
        if len(up) * cell * cell < config.min_surface_area:
            continue
        z = points[up, 2]
        bins = np.floor((z - z.min()) / cell).astype(int)
        counts = np.bincount(bins)
        big = np.nonzero(counts * cell * cell >= config.min_surface_area / 2)[0]
        if len(big) == 0:
            continue
        top_bin = big.max()
        surface = up[np.abs(bins - top_bin) <= 1]
        height = float(np.median(points[surface, 2]))
        above = index[points[index, 2] > height + clearance]
        if len(above) == 0:
            continue
        plate = _part(surface, points, config.box_trim_quantile)
        dist, _ = cKDTree(points[surface, :2]).query(points[above, :2], distance_upper_bound=2 * cell)
        above = above[np.isfinite(dist)]
        if len(above) < config.min_segment_points:
            continue
        edges = neighbour_edges(points[above], config.neighbour_radius_voxels * cell)
        n, comp = connected_components(
            coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(above), len(above))),
            directed=False)
        for c in range(n):
            members = above[comp == c]
            if (len(members) >= config.min_segment_points
                    and _inside_depth(np.median(points[members, :2], axis=0), plate) > config.thin_part / 2):
                labels[members] = next_label
                next_label += 1
    return labels
