"""The geometric (weight-free) perception engine: capture in, instances out."""

import time
from dataclasses import replace

import numpy as np

from backend.box_iou import intersection_volume
from backend.capture.observations import FusedCloud, fuse_point_cloud
from backend.capture.types import Capture
from backend.errors import Fire3DError
from backend.perception.boxes import fit_yaw_box, nms_3d, score_instance, thin_upright
from backend.perception.config import PerceptionConfig
from backend.perception.fragments import merge_fragments
from backend.perception.freespace import FreeSpace, grow_into_unseen, seen_under
from backend.perception.segmentation import drop_small, neighbour_edges, segment_objects
from backend.perception.structure import (
    against_wall,
    find_structure,
    levelled_floor,
    on_structure,
    tall_and_narrow,
    wall_like,
)
from backend.perception.support import (
    HIDDEN_UNDERSIDE,
    find_supports,
    merge_parts,
    on_bottom_board,
    small_item,
    solid_item,
    split_items_off_surfaces,
)
from backend.perception.types import Instance, Instances

HIDDEN_BELOW_SCORE = 0.75
"""Score factor for an object above the floor under which no frame saw (see :func:`perceive_cloud`)."""
SEEN_ONCE_FLOATING_SCORE = 0.5
"""Score factor for an object larger than an item that hangs in mid-air and that mostly one frame saw:
on the dev split the one such piece was a stray surface (a 2.9 m sheet at 1.2 m), no object."""


SPARSE_PIECE_INSIDE = 0.6
"""Share of its points inside a bigger object's box from which a piece that covers its footprint sparsely
is scored as a piece of it (see :func:`lower_pieces_inside`)."""
LOOSE_PIECE_INSIDE = 0.9
"""The same share for a solid piece that nothing holds (see :func:`lower_pieces_inside`)."""


def _fuse_all(capture: Capture, config: PerceptionConfig) -> FusedCloud:
    """The capture's fused cloud, every voxel however few frames saw it."""
    if not capture.has_depth or not capture.has_poses:
        raise Fire3DError(f"{capture.source or 'capture'}: perception needs depth, intrinsics and a pose "
                          "for every frame; estimate them first (python -m backend capture ...)")
    stride = config.pixel_stride or max(1, round(capture.frames[0].width / config.fused_columns))
    return fuse_point_cloud(capture, config.voxel_size, stride)


def _subset(cloud: FusedCloud, keep: np.ndarray) -> FusedCloud:
    keep = np.flatnonzero(keep)
    return FusedCloud(cloud.points[keep], cloud.colors[keep], cloud.normals[keep], cloud.frame[keep],
                      cloud.pixel[keep], cloud.view_count[keep], cloud.voxel_size)


def _split_by_views(cloud: FusedCloud, config: PerceptionConfig, n_frames: int) -> tuple[FusedCloud, FusedCloud]:
    """The voxels enough frames saw (multi-view consistency: a voxel only one frame saw is noise
    unless there is only one frame), and the rest."""
    enough = cloud.view_count >= min(config.min_views, n_frames)
    return _subset(cloud, enough), _subset(cloud, ~enough)


def fuse(capture: Capture, config: PerceptionConfig) -> FusedCloud:
    """The capture's fused cloud, with floating noise (rarely observed voxels) removed."""
    return _split_by_views(_fuse_all(capture, config), config, len(capture.frames))[0]


def surface_normals(points: np.ndarray, view_normals: np.ndarray, neighbours: int = 12) -> np.ndarray:
    """Normals fitted to each point's nearest neighbours (PCA), facing the cameras.

    The fused per-pixel normals fall back to the viewing ray at silhouettes, which on thin
    parts (legs) and edges would read as creases; a local plane fit does not. Open3D's fit (the
    same neighbours and plane) costs a third of a NumPy one: on noisy captures, fitted over 36
    neighbours, it was the costliest step of segmentation.
    """
    import open3d as o3d

    if len(points) <= neighbours:
        return view_normals.astype(np.float64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    normals = np.asarray(cloud.normals).copy()
    flip = np.einsum("ij,ij->i", normals, view_normals) < 0
    normals[flip] *= -1
    return normals


def _take_out_structure(points: np.ndarray, rest: np.ndarray, seg: np.ndarray, structure,
                        config: PerceptionConfig, whole: bool = False,
                        multi_view: np.ndarray | None = None) -> np.ndarray:
    """Segments that are leftover wall, floor or wall fixtures move to the background (label −1).
    ``whole``: the segments are whole objects now, so tall narrow ones (curtains, posts) are
    structure too (before the fragment merge a floor lamp's pole is one). ``multi_view``: per point,
    whether several frames saw it; a segment with such points is judged on them alone (a curtain's
    few single-view specks in front of it do not make it stand out from the wall)."""
    seg = seg.copy()
    for k in range(int(seg.max(initial=-1)) + 1):
        members = seg == k
        part = points[rest[members]]
        if multi_view is not None and multi_view[rest[members]].any():
            part = points[rest[members][multi_view[rest[members]]]]
        if len(part) and (on_structure(part, structure) or against_wall(part, structure, config.wall_fixture_depth)
                or wall_like(part, config.wall_fixture_depth) or (whole and tall_and_narrow(part))):
            structure.mask[rest[members]] = True
            seg[members] = -1
    return seg


def _add_single_view(points, colors, normals, view_count, rest, seg, structure, single: FusedCloud,
                     config: PerceptionConfig):
    """The cloud with the voxels too few frames saw (``single``) added where they extend a segment or
    form one of their own: a mug deep in a shelf that one frame saw, the lower boards of a shelf.

    On clean depth such a voxel is a real surface, seen once. The multi-view segments keep their
    labels: the new voxels are segmented together with them; where a segment holds labelled
    multi-view points its new voxels take their label, where it holds only new voxels it is a new
    segment, and where its multi-view points are all unlabelled (noise) its new voxels are dropped.
    Voxels in a structural plane's slab are left out. Returns the extended arrays."""
    extra = single.points
    keep = np.ones(len(extra), bool)
    for (kind, plane), width in zip(structure.planes, structure.widths, strict=True):
        dist = extra @ plane[:3] + plane[3]
        keep &= np.abs(dist) >= 1.5 * width
        if kind == "floor":
            keep &= dist > 0
    new = np.flatnonzero(keep)
    if len(new) == 0:
        return points, colors, normals, view_count, rest, seg, structure
    n0 = len(points)
    points = np.vstack([points, extra[new]])
    colors = np.vstack([colors, single.colors[new]])
    normals = np.vstack([normals, single.normals[new].astype(np.float64)])
    view_count = np.r_[view_count, single.view_count[new]]
    joint_rest = np.r_[rest, n0 + np.arange(len(new))]
    # Normals for the new voxels only, fitted over both kinds: the multi-view ones keep theirs.
    normals[n0:] = surface_normals(points[joint_rest], normals[joint_rest], config.normal_neighbours)[len(rest):]
    joint = segment_objects(points[joint_rest], normals[joint_rest], colors[joint_rest], config)
    old, mine = joint[:len(rest)], joint[len(rest):]
    label = np.full(len(new), -1)
    next_label = int(seg.max(initial=-1)) + 1
    for j in np.unique(mine[mine >= 0]):
        held = seg[(old == j) & (seg >= 0)]
        if len(held):
            label[mine == j] = np.bincount(held).argmax()
        elif not np.any(old == j):
            label[mine == j] = next_label
            next_label += 1
    kept = label >= 0
    take = np.r_[np.arange(n0), n0 + np.flatnonzero(kept)]
    points, colors, normals, view_count = points[take], colors[take], normals[take], view_count[take]
    rest = np.r_[rest, n0 + np.arange(int(kept.sum()))]
    seg = np.r_[seg, label[kept]]
    structure = replace(structure, mask=np.r_[structure.mask, np.zeros(int(kept.sum()), bool)])
    return points, colors, normals, view_count, rest, seg, structure


def lower_pieces_inside(scores: list[float], boxes: list, members: list[np.ndarray], points: np.ndarray,
                        held: list[bool], config: PerceptionConfig) -> list[float]:
    """Scores with ``config.fragment_score`` applied to each piece lying within the box of a bigger object
    scored above the threshold: with ``SPARSE_PIECE_INSIDE`` of its points when it covers its footprint
    sparsely (no :func:`~backend.perception.support.solid_item`: a shelf's board, a seat cut from its
    chair, three mugs merged along a shelf's bottom board); with ``LOOSE_PIECE_INSIDE`` and touching that
    object when it is solid but nothing holds it (``held``: a desk's drawer pedestal, a stool's legs). On
    the dev split the seven pieces so found at the default threshold were all false positives; solid or
    small (:func:`~backend.perception.support.small_item`) items on a shelf (held), a keyboard on its
    desk (0.46 inside) and a box standing clear under a table are left as they are. A piece already
    scored as a fragment is lowered again, below the default threshold: sparing it cost one more false
    positive on the dev scan tier (precision 0.925 -> 0.902)."""
    from scipy.spatial import cKDTree

    kept = [j for j, s in enumerate(scores) if s >= config.min_score]
    out = list(scores)
    reach = config.neighbour_radius_voxels * config.voxel_size
    for k, index in enumerate(members):
        solid = solid_item(boxes[k], len(index), config.voxel_size)
        if held[k] and (solid or small_item(boxes[k], len(index), config.voxel_size)):
            continue
        part = points[index]
        for j in kept:
            if j == k or boxes[j].volume <= boxes[k].volume:
                continue
            inside = np.mean(boxes[j].contains(part, margin=config.voxel_size))
            if inside < (LOOSE_PIECE_INSIDE if solid else SPARSE_PIECE_INSIDE):
                continue
            if not solid or np.isfinite(cKDTree(points[members[j]]).query(part, distance_upper_bound=reach)[0]).any():
                out[k] *= config.fragment_score
                break
    return out


INTERLOCKED_SHARE = 0.4
"""Share of each box's volume inside the other's from which two kept objects of one colour and one support
are two pieces of one object (see :func:`join_interlocked`)."""
HANGING_INSIDE = 0.6
"""Share of a hanging piece's points inside a kept object's box of its colour from which it is a piece of it."""
SAME_COLOUR = 0.2
"""RGB distance (0–√3) of two pieces' mean colours under which they share their colour."""


def join_interlocked(kept: np.ndarray, scores: list[float], supports: list, bottoms: list[float], boxes: list,
                     members: list[np.ndarray], points: np.ndarray, colors: np.ndarray, floor_z: float,
                     config: PerceptionConfig) -> np.ndarray:
    """The kept objects after joining into a better-scored one each piece of it (its points, a box round
    both; what rested on the piece rests on the joined object). A piece shares the object's colour
    (``SAME_COLOUR``) and either rests on the same support with their boxes interlocked, each holding
    ``INTERLOCKED_SHARE`` of the other's volume (on the dev scan tier a shelf's side panel and top beside its
    boards, 0.58 / 0.46, and an armchair's back and seat over its base and arms, 0.55 / 0.76, each scored 1.0
    as an object of its own), or hangs (nothing holds it, its bottom over ``HIDDEN_UNDERSIDE`` up) with
    ``HANGING_INSIDE`` of its points in the object's box (that shelf's side panel's top, cut off at 0.59 m).
    An object standing under another (a stool or a chair under a table) holds a small share of the bigger
    box: no true pair on the dev split interlocked by more than 0.23 / 0.98 (a desk's drawer pedestal)."""
    out: list[int] = []
    colour = {int(k): colors[members[k]].mean(axis=0) for k in kept}
    for k in kept:
        k = int(k)
        hangs = supports[k] is None and bottoms[k] - floor_z > HIDDEN_UNDERSIDE
        into = next((j for j in out if supports[j] != k and np.linalg.norm(colour[j] - colour[k]) < SAME_COLOUR and (
            (supports[j] == supports[k] and intersection_volume(boxes[j], boxes[k])
             >= INTERLOCKED_SHARE * max(boxes[j].volume, boxes[k].volume))
            or (hangs and np.mean(boxes[j].contains(points[members[k]], margin=config.voxel_size)) >= HANGING_INSIDE))),
            None)
        if into is None:
            out.append(k)
            continue
        members[into] = np.r_[members[into], members[k]]
        bottoms[into] = min(bottoms[into], bottoms[k])
        boxes[into] = fit_yaw_box(points[members[into]], bottoms[into], config.box_trim_quantile)
        colour[into] = colors[members[into]].mean(axis=0)
        scores[into] = max(scores[into], scores[k])
        for s, held in enumerate(supports):
            if held == k:
                supports[s] = into
        supports[k] = into
    return np.array(out, int)


def take_in_stems(kept: np.ndarray, supports: list, bottoms: list[float], boxes: list, members: list[np.ndarray],
                  points: np.ndarray, config: PerceptionConfig) -> None:
    """In place: each kept object that rests on a pole left out (a :func:`~backend.perception.boxes.thin_upright`
    piece, thin both ways, scored as a piece that cannot stand) standing under it takes that pole in as
    its stem, boxed down to the stem's bottom: a lamp's shade whose stem a scan cut off. On the dev split
    the one such shade, boxed alone, hung 1.3 m up as a false positive and its lamp went unfound. A slab
    is no stem, and a stem goes to one object only."""
    taken = set()
    for k in kept:
        stem = supports[k]
        if stem is None or stem in kept or stem in taken or not _pole_under(boxes[stem], boxes[k]):
            continue
        taken.add(stem)
        members[k] = np.r_[members[k], members[stem]]
        boxes[k] = fit_yaw_box(points[members[k]], bottoms[stem], config.box_trim_quantile)
        supports[k], supports[stem] = supports[stem], None


def _pole_under(piece, box) -> bool:
    """Is ``piece`` a pole (:func:`~backend.perception.boxes.thin_upright`, under 8 cm both ways) standing
    under ``box``, within 10 cm of its footprint (the dev scan lamp's pole stood 3.5 cm out from under the
    edge of its shade)?"""
    if not thin_upright(piece) or piece.extents[:2].max() >= 0.08:
        return False
    return bool(box.contains(np.r_[piece.center[:2], box.center[2]][None], margin=0.1)[0])


def perceive_cloud(cloud: FusedCloud, config: PerceptionConfig | None = None,
                   timings: dict[str, float] | None = None, free: FreeSpace | None = None,
                   floor_z: float | None = None, single_view: FusedCloud | None = None) -> Instances:
    """Instances of an already fused cloud (see :func:`perceive`); with ``free`` (the capture's
    observed free space) boxes grow into the unseen space behind what was seen from one side;
    ``floor_z``: the floor height the capture gives (:func:`~backend.perception.structure.levelled_floor`); with
    ``single_view`` (the voxels the fusion left out as seen by too few frames) on clean depth those
    are added where they form surfaces of their own (:func:`_add_single_view`)."""
    config = config or PerceptionConfig()
    timings = {} if timings is None else timings
    t = time.perf_counter()
    points, colors = cloud.points, cloud.colors
    structure = find_structure(points, cloud.normals, config, floor_z)
    timings["structure"] = time.perf_counter() - t

    t = time.perf_counter()
    rest = np.nonzero(~structure.mask)[0]
    if config.noise_adaptive and structure.noise > config.noisy_above:
        # Noisy depth: fit normals over wider neighbourhoods and demand deeper creases to cut.
        config = replace(config, normal_neighbours=3 * config.normal_neighbours,
                         concavity_cut=config.noisy_concavity_cut)
    normals = cloud.normals.astype(np.float64)
    normals[rest] = surface_normals(points[rest], normals[rest], config.normal_neighbours)
    # One neighbour graph for the segmentation and the fragment merge (the same points and radius).
    edges = neighbour_edges(points[rest], config.neighbour_radius_voxels * config.voxel_size)
    seg = segment_objects(points[rest], normals[rest], colors[rest], config, edges)
    view_count, multi_view = cloud.view_count, None
    if single_view is not None and len(single_view) and structure.noise <= config.noisy_above:
        points, colors, normals, view_count, rest, seg, structure = _add_single_view(
            points, colors, normals, view_count, rest, seg, structure, single_view, config)
        edges = None  # new points: the fragment merge builds its own graph
        multi_view = np.arange(len(points)) < len(cloud)
    timings["segmentation"] = time.perf_counter() - t

    t = time.perf_counter()
    clearance = max(2 * config.plane_distance, 3 * structure.noise)
    seg = split_items_off_surfaces(points[rest], normals[rest], seg, clearance, config)
    seg = merge_parts(points[rest], normals[rest], seg, structure.floor_z, config)
    # Structure is taken out before the fragment merge (so a picture does not join the cabinet under
    # it) and again after it (a whiteboard cut into pieces is only wall-like once rejoined).
    seg = _take_out_structure(points, rest, seg, structure, config, multi_view=multi_view)
    seg, fragment = merge_fragments(points[rest], normals[rest], seg, structure.floor_z, clearance, config,
                                     structure.floor_unseen, edges)
    seg = _take_out_structure(points, rest, seg, structure, config, whole=True, multi_view=multi_view)
    seg = drop_small(seg, config.min_object_points)
    supports, bottoms = find_supports(points[rest], normals[rest], seg, structure.floor_z, config)
    timings["support"] = time.perf_counter() - t

    t = time.perf_counter()
    typical_views = float(np.median(cloud.view_count)) if len(cloud) else 1.0
    members = [rest[seg == k] for k in range(len(bottoms))]
    boxes = [fit_yaw_box(points[index], bottoms[k], config.box_trim_quantile) for k, index in enumerate(members)]
    # Above the floor with no frame seeing under it: the visible top of something whose lower part no frame
    # saw (an armchair's arm behind its body). On the dev split 7 pieces scored so, no object.
    raised = [k for k in range(len(boxes)) if bottoms[k] - structure.floor_z > HIDDEN_UNDERSIDE]
    hidden_below = set()
    if free is not None and raised and not structure.floor_unseen:  # where no frame saw the floor, none saw under
        under = seen_under([boxes[k] for k in raised], structure.floor_z, free, config.voxel_size / 2)
        hidden_below = {k for k, seen in zip(raised, under) if seen < 0.1}
    scores, held_by = [], []
    for k, index in enumerate(members):
        box = boxes[k]
        floating = supports[k] is None and bottoms[k] - structure.floor_z > HIDDEN_UNDERSIDE  # hangs
        held = supports[k] is not None or (bottoms[k] == structure.floor_z and on_bottom_board(
            k, boxes, members, points, config.voxel_size, config.neighbour_radius_voxels * config.voxel_size))
        score = score_instance(len(index), box, float(view_count[index].mean()), typical_views,
                               held=held, floating=floating, item=small_item(box, len(index), config.voxel_size))
        if fragment[seg == k].mean() > 0.5:
            score *= config.fragment_score  # may be a piece of what holds it
        if k in hidden_below:
            score *= HIDDEN_BELOW_SCORE
        if (floating and box.extents.max() > 0.25 and multi_view is not None
                and np.mean(~multi_view[index]) > 0.5):
            score *= SEEN_ONCE_FLOATING_SCORE
        scores.append(score)
        held_by.append(held)
    scores = lower_pieces_inside(scores, boxes, members, points, held_by, config)
    kept = nms_3d(boxes, np.array(scores), config.nms_iou) if boxes else np.zeros(0, int)
    kept = np.array([k for k in kept if scores[k] >= config.min_score], int)
    kept = join_interlocked(kept, scores, supports, bottoms, boxes, members, points, colors, structure.floor_z, config)
    take_in_stems(kept, supports, bottoms, boxes, members, points, config)
    if free is not None and len(kept):
        walls = np.array([plane for kind, plane in structure.planes if kind == "wall"]).reshape(-1, 4)
        for k in kept:
            own = np.zeros(len(points), bool)
            own[members[k]] = True
            boxes[k] = grow_into_unseen(boxes[k], points[members[k]], normals[members[k]], free, points, own,
                                        walls, config.voxel_size, config.voxel_size / 2)
    new_id = {int(k): f"obj_{n:03d}" for n, k in enumerate(kept)}
    instances = []
    if structure.mask.any():
        bg = np.nonzero(structure.mask)[0]
        instances.append(Instance("background", "background", 1.0, fit_yaw_box(points[bg], trim=0.0), bg))
    for k in kept:
        support, seen = supports[k], set()
        while support is not None and support not in new_id and support not in seen:
            seen.add(support)  # it rests on something left out: it rests on what holds that
            support = supports[support]
        instances.append(Instance(new_id[int(k)], "object", scores[k], boxes[k], members[k],
                                  support="background" if support is None else new_id.get(support)))
    timings["boxes"] = time.perf_counter() - t
    return Instances(points, colors, normals, instances, timings)


def perceive(capture: Capture, config: PerceptionConfig | None = None) -> Instances:
    """Find the background and every object of a posed RGB-D capture.

    Fuses the frames into a voxel cloud, takes out the room structure (floor, walls, ceiling),
    splits the rest into objects at concave creases and colour edges, rejoins legs and backs
    with what they hold up, joins every piece that could not stand on its own to its neighbour
    (fragments.py), leaves wall fixtures to the background, and gives each object a yaw box down
    to its support and a score.
    """
    config = config or PerceptionConfig()
    timings: dict[str, float] = {}
    t = time.perf_counter()
    cloud, single_view = _split_by_views(_fuse_all(capture, config), config, len(capture.frames))
    free = FreeSpace(capture)
    timings["fusion"] = time.perf_counter() - t
    instances = perceive_cloud(cloud, config, timings, free, levelled_floor(capture), single_view)
    instances.timings_s["total"] = sum(v for k, v in timings.items() if k != "total")
    return instances



class GeometricPerception:
    """The weight-free engine of this module behind the perception engine protocol."""

    def __init__(self, config):
        self.config = config.perception

    def perceive(self, capture: Capture, job) -> Instances:
        job.report("perception", 0.0, f"fusing {len(capture.frames)} frames")
        return perceive(capture, self.config)
