"""Perception keeps articulated furniture whole and still separates touching and stacked objects.

The crease cut used to shatter chairs at their own joints (issue 9): a multi-part ShapeNet chair
and an office swivel chair must each come out as exactly one object, alone and pushed against a
table; two touching boxes and a box on a box stay two. Rooms are 160×120 with 24 frames.
"""

import numpy as np
import pytest
from perception_scenes import box_mesh, box_surface, iou_best, model_meshes, render_room, table_meshes

from backend.box_iou import box_iou_3d
from backend.eval.synth import furniture
from backend.perception import perceive


def _objects_over(instances, gt_box, min_overlap=0.02):
    """Predicted objects that overlap ``gt_box`` at all (a fragment of it would)."""
    return [o for o in instances.objects if box_iou_3d(o.obb, gt_box) > min_overlap]


def _segments_left(parts) -> int:
    """How many segments :func:`merge_fragments` leaves of ``parts``, (label, (points, normals)) each,
    over a floor at z = 0."""
    from backend.perception.config import PerceptionConfig
    from backend.perception.fragments import merge_fragments

    points = np.concatenate([p for _, (p, _) in parts])
    normals = np.concatenate([n for _, (_, n) in parts])
    labels = np.concatenate([np.full(len(p), k) for k, (p, _) in parts])
    merged, _ = merge_fragments(points, normals, labels, 0.0, 0.05, PerceptionConfig())
    return len(np.unique(merged[merged >= 0]))


def _chair_scene(model, pushed: bool):
    objects = [(model_meshes(model, (0.0, -0.1), 0.0), [0.3, 0.3, 0.6])]
    if pushed:  # the chair faces +Y; the table's near edge 5 mm from its front
        depth = furniture.centered(model).mesh.extents[1]
        objects.append((table_meshes([0.0, depth / 2 - 0.1 + 0.405], [1.2, 0.8], 0.75), [0.6, 0.45, 0.3]))
    return render_room(objects, n_frames=24)


def _check_one_chair(model, pushed: bool):
    capture, gt = _chair_scene(model, pushed)
    instances = perceive(capture)
    over = _objects_over(instances, gt[0])
    assert len(over) == 1, f"the chair came out as {len(over)} pieces: {[o.obb.extents.round(2) for o in over]}"
    assert box_iou_3d(over[0].obb, gt[0]) > 0.5
    if pushed:
        table = max(instances.objects, key=lambda o: box_iou_3d(o.obb, gt[1]))
        assert table.id != over[0].id, "the chair merged with the table"
        assert box_iou_3d(table.obb, gt[1]) > 0.75
        assert len(instances.objects) == 2


@pytest.mark.parametrize("pushed", [False, True], ids=["alone", "against_table"])
def test_multi_part_shapenet_chair_is_one_object(shared_data, pushed):
    model = furniture.shapenet_chair(np.random.default_rng(0), shared_data / "object_meshes", "shapenet_chair_a")
    if model is None:
        pytest.skip("the ShapeNet chair is missing from object_meshes")
    _check_one_chair(model, pushed)


@pytest.mark.parametrize("pushed", [False, True], ids=["alone", "against_table"])
def test_swivel_chair_is_one_object(pushed):
    _check_one_chair(furniture.swivel_chair(np.random.default_rng(1)), pushed)


def test_touching_and_stacked_boxes_stay_two():
    objects = [([box_mesh([0.5, 0.2, 0.25], [0.5, 0.4, 0.5])], [0.7, 0.3, 0.2]),
               ([box_mesh([0.5, 0.2, 0.62], [0.35, 0.3, 0.24])], [0.7, 0.3, 0.2]),    # stacked, same colour
               ([box_mesh([-0.6, 0.6, 0.2], [0.4, 0.4, 0.4])], [0.3, 0.5, 0.6]),
               ([box_mesh([-0.195, 0.6, 0.15], [0.4, 0.35, 0.3])], [0.3, 0.5, 0.6])]  # 5 mm from it
    capture, gt = render_room(objects, n_frames=16)
    instances = perceive(capture)
    assert len(instances.objects) == 4
    for g in gt:
        assert iou_best([o.obb for o in instances.objects], g) > 0.6


def test_seat_corner_on_one_leg_joins_its_chair():
    """Dev sparse s0: a chair's seat was seen only in part, so the crease cut left a corner of the seat
    on one front leg apart from the back, the rear legs and the seat's rear strip. The corner touches
    the floor, but its weight is not over its one foot: it cannot stand alone, so it joins the rest."""

    parts = [  # label 0: back, rear legs, seat's rear strip; label 1: a seat corner on its leg
        (0, box_surface([-0.24, -0.2, 0.42], [0.24, -0.16, 0.84])),
        (0, box_surface([-0.22, -0.2, 0.03], [-0.18, -0.16, 0.42], faces="+x -x +y -y")),
        (0, box_surface([0.18, -0.2, 0.03], [0.22, -0.16, 0.42], faces="+x -x +y -y")),
        (0, box_surface([-0.24, -0.16, 0.42], [0.24, -0.1, 0.45], faces="+z")),
        (1, box_surface([-0.24, -0.08, 0.42], [-0.06, 0.2, 0.45], faces="+z")),
        (1, box_surface([-0.22, 0.14, 0.03], [-0.18, 0.18, 0.42], faces="+x -x +y -y")),
    ]
    assert _segments_left(parts) == 1, "the seat corner stayed apart from its chair"


def test_box_seen_from_the_front_stands_alone():
    """A box seen from the front and above has feet only along its front edge, and a seat corner on
    one leg only under that leg: the box stands on its own, the corner does not."""
    from backend.perception.boxes import fit_yaw_box
    from backend.perception.fragments import stands_alone

    box_points, _ = box_surface([0.0, 0.0, 0.03], [0.4, 0.3, 0.35], faces="-y +z")
    assert stands_alone(box_points, fit_yaw_box(box_points, 0.0), 0.04)
    seat, _ = box_surface([-0.24, -0.08, 0.42], [-0.06, 0.2, 0.45], faces="+z")
    leg, _ = box_surface([-0.22, 0.14, 0.03], [-0.18, 0.18, 0.42], faces="+x -x +y -y")
    corner = np.concatenate([seat, leg])
    assert not stands_alone(corner, fit_yaw_box(corner, 0.0), 0.04)


def test_floating_table_top_does_not_hang_off_its_mug():
    """Dev scan s2: a table top whose legs no frame saw floats, and the only piece it touched was the mug
    standing on it, so it 'hung off' the mug and took it (and then the bottle and a toy) in. What rests
    on a piece cannot hold it up: the top and the mug stay two."""

    top = box_surface([-0.5, -0.4, 0.56], [0.5, 0.4, 0.75], faces="+z +x -x +y -y")
    mug = box_surface([0.1, -0.1, 0.75], [0.2, 0.0, 0.85], faces="+z +x -x +y -y")
    assert _segments_left([(0, top), (1, mug)]) == 2, "the table top took in the mug standing on it"


def test_plant_foliage_on_its_stems_joins_its_pot():
    """Dev noisy s1: a plant's foliage, cut from its pot at the crease where the stems enter it, rested
    on the pot's soil as an item would and came out as an object of its own. Its lowest points are the
    stems, bunched at the middle of its footprint: it stands on a stalk, so it joins its pot."""
    model = furniture.plant(np.random.default_rng(3))
    capture, gt = render_room([(model_meshes(model), [0.3, 0.6, 0.3])], n_frames=24)
    instances = perceive(capture)
    over = _objects_over(instances, gt[0])
    assert len(over) == 1, f"the plant came out as {len(over)} pieces: {[o.obb.extents.round(2) for o in over]}"
    assert box_iou_3d(over[0].obb, gt[0]) > 0.5


def test_table_lamp_whose_base_the_table_top_took_stays_apart():
    """Test cluttered s1003 (seen after the stalk rule was chosen, so its figure no longer counts as
    unseen): the table top's segment took a table lamp's base, and the lamp's pole and shade, standing
    on the base on a stalk, joined the table. A stalk's holder is its pot, not a table many times its
    footprint: the table and the lamp stay two."""

    top = box_surface([-0.6, -0.4, 0.71], [0.6, 0.4, 0.75], faces="+z +x -x +y -y")
    base = box_surface([0.1, -0.1, 0.75], [0.3, 0.1, 0.78], faces="+z +x -x +y -y")
    pole = box_surface([0.19, -0.01, 0.78], [0.21, 0.01, 1.15], faces="+x -x +y -y")
    shade = box_surface([0.05, -0.15, 1.15], [0.35, 0.15, 1.35], faces="+z +x -x +y -y")
    parts = [(0, top), (0, base), (1, pole), (1, shade)]
    assert _segments_left(parts) == 2, "the lamp on its stalk joined the table under it"


@pytest.mark.parametrize("below, panel", [
    (([-0.75, -0.44, 0.0], [0.75, -0.04, 0.5]), ([-0.6, -0.05, 0.75], [0.6, 0.0, 1.45])),  # a TV over its stand
    (([-0.6, -0.48, 0.0], [0.6, -0.03, 0.8]), ([-0.25, -0.03, 1.0], [0.25, 0.0, 1.4])),  # a picture over a sideboard
])
def test_a_panel_hung_on_the_wall_over_furniture_stays_apart_from_it(below, panel):
    """The wall (y = 0) is taken out before the merge, so a hung panel touches nothing; the furniture
    under it stands a few centimetres off the wall. Joining a floating panel to what lies within a few
    centimetres of its middle (once tried for chair backs over a seat's edge) merged both; they stay two."""

    parts = [(0, box_surface(*below, faces="+z +x -x -y")), (1, box_surface(*panel, faces="+z -z +x -x -y"))]
    assert _segments_left(parts) == 2


def test_pieces_inside_a_bigger_object_score_low():
    """Dev sparse s1, noisy s3, scan s0: a loose shelf board, a seat cut from its chair and three mugs
    merged along a shelf's bottom board lay within a bigger object's box, covering their footprints
    sparsely; dev cluttered s1 and one-sided s3: a desk's drawer pedestal and a stool's legs, solid,
    held by nothing, lay wholly within their desk's or stool's box, touching it. Each scored as an
    object; each scores as a fragment now. A solid box standing clear under a table (inside the
    table's box too) keeps its score."""
    from backend.perception.boxes import fit_yaw_box
    from backend.perception.config import PerceptionConfig
    from backend.perception.pipeline import lower_pieces_inside

    top = box_surface([-0.6, -0.4, 0.71], [0.6, 0.4, 0.75], faces="+z +x -x +y -y")[0]
    legs = [box_surface([x - 0.025, y - 0.025, 0.0], [x + 0.025, y + 0.025, 0.71], faces="+x -x +y -y")[0]
            for x in (-0.5, 0.5) for y in (-0.3, 0.3)]
    table = np.concatenate([top] + legs)
    box_under = box_surface([-0.3, -0.2, 0.0], [0.1, 0.1, 0.3], faces="+z +x -x +y -y")[0]
    board = box_surface([0.15, -0.3, 0.3], [0.45, 0.3, 0.32], faces="+z")[0]
    pedestal = box_surface([-0.58, -0.1, 0.0], [-0.3, 0.3, 0.69], faces="+z +x -x +y -y")[0]  # touches a leg
    parts = [table, box_under, board, pedestal]
    points = np.concatenate(parts)
    members = np.split(np.arange(len(points)), np.cumsum([len(p) for p in parts])[:-1])
    boxes = [fit_yaw_box(points[m], bottom) for m, bottom in zip(members, [0.0, 0.0, None, 0.0], strict=True)]
    config = PerceptionConfig()
    scores = lower_pieces_inside([1.0] * 4, boxes, members, points, [False] * 4, config)
    assert scores[:2] == [1.0, 1.0], "the table or the box standing clear under it lost its score"
    assert scores[2] == config.fragment_score, "the loose board inside the table's box kept its score"
    assert scores[3] == config.fragment_score, "the pedestal touching the table inside its box kept its score"


def _tier(z0, z1, half=0.34):
    """One open tier of a shelf ``2 * half`` × 0.30 m: two side panels, a back panel and its top board."""
    return [box_surface([-half, -0.15, z0], [-half + 0.02, 0.15, z1], faces="+x -x +y -y"),
            box_surface([half - 0.02, -0.15, z0], [half, 0.15, z1], faces="+x -x +y -y"),
            box_surface([-half + 0.02, 0.13, z0], [half - 0.02, 0.15, z1], faces="-y +y"),
            box_surface([-half + 0.02, -0.15, z1 - 0.02], [half - 0.02, 0.13, z1], faces="+z")]


@pytest.mark.parametrize("lower, upper, parts_left", [
    (_tier(0.0, 0.42), _tier(0.42, 0.64), 1),  # a shelf's open tier on the tier below
    (_tier(0.0, 0.42, 0.2), [box_surface([-0.2, -0.15, 0.42], [0.2, 0.15, 0.72])], 2),  # a box flush on one
    ([box_surface([-0.2, -0.15, 0.0], [0.2, 0.15, 0.4])], [box_surface([-0.2, -0.15, 0.4], [0.2, 0.15, 0.5])], 2),
], ids=["open_tier", "solid_box", "flat_box_on_a_box"])
def test_open_tier_on_a_tier_below_joins_it(lower, upper, parts_left):
    """Dev scan s0: a shelf came out as four pieces stacked tier on tier, each resting on the board of
    the one below, so each stood as an item on a surface. A piece that is no solid item (a long, open
    tier) resting on one with the same footprint is the next tier of it, and joins it; a solid box of
    the same footprint stacked on it stays an object of its own, and so does a flat box (no solid item)
    on a solid box."""

    parts = [(0, p) for p in lower] + [(1, p) for p in upper]
    assert _segments_left(parts) == parts_left


def test_flat_box_held_by_a_shelf_board_keeps_its_score():
    """Dev one-sided s0: a 24 x 12 x 7 cm box on a shelf's board, seen by 43 frames, lay inside the
    shelf's box and, being flat, counted as no solid item, so it was flagged as a piece of the shelf and
    scored so twice over (0.56 -> 0.14) and left out. A small item that a board holds is an object of its
    own: no fragment flag, and its score stays."""
    from backend.perception.boxes import fit_yaw_box
    from backend.perception.config import PerceptionConfig
    from backend.perception.fragments import merge_fragments
    from backend.perception.pipeline import lower_pieces_inside

    shelf = [box_surface([x, 0, 0], [x + 0.02, 0.3, 1.2], "-x +x") for x in (-0.4, 0.38)]
    shelf += [box_surface([-0.38, 0, z], [0.38, 0.3, z + 0.02], "+z -y") for z in (0.05, 0.45, 0.85)]
    item = box_surface([-0.12, 0.1, 0.47], [0.12, 0.22, 0.54], "+z -x +x -y +y")
    points = np.concatenate([p for p, _ in shelf] + [item[0]])
    normals = np.concatenate([n for _, n in shelf] + [item[1]])
    labels = np.r_[np.zeros(len(points) - len(item[0]), int), np.ones(len(item[0]), int)]
    merged, fragment = merge_fragments(points, normals, labels, 0.0, 0.05, PerceptionConfig())
    assert len(np.unique(merged)) == 2 and not fragment[labels == 1].any(), "the box was flagged a shelf piece"
    members = [np.flatnonzero(labels == 0), np.flatnonzero(labels == 1)]
    boxes = [fit_yaw_box(points[m], bottom) for m, bottom in zip(members, [0.0, None], strict=True)]
    scores = lower_pieces_inside([1.0, 1.0], boxes, members, points, [False, True], PerceptionConfig())
    assert scores == [1.0, 1.0], "the box on the shelf's board was scored as a piece of the shelf"


def test_chair_back_floating_over_its_seats_rear_edge_joins_it():
    """Dev cluttered s0: a chair's back, cut from its seat with the joint unseen, floated 4 cm over the
    seat's rear edge, its centre just behind the seat's footprint, so nothing held it up and it was
    scored as an object (the seat as another). A thin upright panel a few centimetres over the edge of
    what is about as wide joins it (a screen hung 25 cm over its stand stays apart: the test above)."""

    seat = box_surface([-0.26, -0.25, 0.0], [0.26, 0.24, 0.59], faces="+z +x -x +y -y")
    back = box_surface([-0.235, 0.28, 0.63], [0.235, 0.33, 1.14], faces="+z +x -x +y -y")
    assert _segments_left([(0, seat), (1, back)]) == 1, "the chair's back stayed apart from its seat"


def test_row_of_mugs_on_a_bottom_board_stays_apart():
    """Dev noisy s3: three mugs in a row on a shelf's bottom board (the floor plane takes the board), 2 cm
    apart, each narrower than a leg, were joined one into the next as slivers on the floor (a castor, a
    foot disc) and came out as one 42 cm object. A solid item is no sliver: the three stay three."""

    mugs = [box_surface([x, 0.0, 0.0], [x + 0.09, 0.08, h], faces="+z +x -x +y -y")
            for x, h in ((0.0, 0.09), (0.11, 0.11), (0.22, 0.13))]
    assert _segments_left(list(enumerate(mugs))) == 3, "the row of mugs came out as fewer objects"


def _join(parts, colours, bottoms=None, supports=None):
    """How many objects :func:`join_interlocked` leaves of ``parts`` (point sets, each with its colour, on
    the floor at z = 0 or boxed from ``bottoms``, held by ``supports`` or by nothing), all kept."""
    from backend.perception.boxes import fit_yaw_box
    from backend.perception.config import PerceptionConfig
    from backend.perception.pipeline import join_interlocked

    points = np.concatenate(parts)
    colors = np.concatenate([np.tile(c, (len(p), 1)) for p, c in zip(parts, colours, strict=True)])
    members = list(np.split(np.arange(len(points)), np.cumsum([len(p) for p in parts])[:-1]))
    bottoms = bottoms or [0.0] * len(parts)
    boxes = [fit_yaw_box(points[m], bottom) for m, bottom in zip(members, bottoms, strict=True)]
    kept = join_interlocked(np.arange(len(parts)), [1.0] * len(parts), supports or [None] * len(parts), list(bottoms),
                            boxes, members, points, colors, 0.0, PerceptionConfig())
    return len(kept)


def test_interlocked_pieces_of_one_colour_are_one_object():
    """Dev scan s0 and s2: a shelf's boards came out apart from its side panel and top, an armchair's back
    and seat apart from its base and arms; each pair's boxes held half of each other, both pieces of one
    colour on the floor, each scored 1.0. They are one object. A stool of the table's own colour standing
    under a side table, and two boxes of one colour side by side, stay two."""
    wood, blue = [0.5, 0.35, 0.2], [0.2, 0.4, 0.8]
    boards = np.concatenate([box_surface([-0.38, -0.15, z], [0.3, 0.15, z + 0.02], faces="+z")[0]
                             for z in (0.1, 0.3, 0.5, 0.7)])
    side_and_top = np.concatenate([box_surface([0.36, -0.15, 0.0], [0.38, 0.15, 0.96], faces="+x -x")[0],
                                   box_surface([-0.05, -0.15, 0.94], [0.38, 0.15, 0.96], faces="+z")[0]])
    assert _join([boards, side_and_top], [wood, wood]) == 1, "the shelf's boards stayed apart from its side"

    top = box_surface([-0.3, -0.3, 0.56], [0.3, 0.3, 0.6], faces="+z +x -x +y -y")[0]
    legs = [box_surface([x - 0.02, y - 0.02, 0.0], [x + 0.02, y + 0.02, 0.56], faces="+x -x +y -y")[0]
            for x in (-0.25, 0.25) for y in (-0.25, 0.25)]
    stool = box_surface([-0.18, -0.18, 0.0], [0.18, 0.18, 0.4], faces="+z +x -x +y -y")[0]
    assert _join([np.concatenate([top] + legs), stool], [wood, wood]) == 2, "the stool under the table joined it"

    left = box_surface([-0.5, -0.2, 0.0], [0.0, 0.2, 0.4])[0]
    right = box_surface([0.005, -0.2, 0.0], [0.4, 0.2, 0.5])[0]
    assert _join([left, right], [blue, blue]) == 2, "two boxes side by side joined"


def test_piece_hanging_inside_an_object_of_its_colour_joins_it():
    """Dev scan s0: the top of a shelf's side panel, cut off at 0.59 m, hung in the shelf's box and scored
    0.47 as an object of its own. A piece of the shelf's colour hanging inside it joins it; a red box whose
    board went unseen, hanging in the same place, stays apart."""
    wood, red = [0.5, 0.35, 0.2], [0.8, 0.2, 0.2]
    shelf = np.concatenate([box_surface([-0.38, -0.15, 0.0], [0.38, 0.15, 0.96], faces="+x +y +z")[0]]
                           + [box_surface([-0.38, -0.15, z], [0.38, 0.15, z + 0.02], faces="+z")[0]
                              for z in (0.1, 0.3, 0.5, 0.7)])
    panel = box_surface([-0.38, -0.15, 0.6], [-0.36, 0.15, 0.94], faces="+x -x")[0]
    assert _join([shelf, panel], [wood, wood], [0.0, 0.6]) == 1, "the panel's top stayed apart from its shelf"
    box = box_surface([-0.1, -0.1, 0.6], [0.1, 0.1, 0.8])[0]
    assert _join([shelf, box], [wood, red], [0.0, 0.6]) == 2, "the red box joined the shelf"


def test_a_hanging_board_never_joins_the_box_resting_on_it():
    """A wall board of a box's colour, 1.2 m up, lies inside the box's box (its top is the box's bottom):
    joined into the box, the box would rest on itself."""
    wood = [0.5, 0.35, 0.2]
    box = box_surface([-0.15, -0.15, 1.2], [0.15, 0.15, 1.4])[0]
    board = box_surface([-0.15, -0.15, 1.18], [0.15, 0.15, 1.2], faces="+z")[0]
    assert _join([box, board], [wood, wood], [1.2, 1.18], supports=[1, None]) == 2
