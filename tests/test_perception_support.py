"""Perception failure classes of the benchmark's dev split, each pinned on a small ray-cast room (issue 9).

- a cabinet's top, the highest surface a camera that never looks up sees, is no ceiling;
- a picture on the wall over a side table does not join the table;
- a table top whose legs went unseen stands on the floor.
Rooms are 160×120 with 16-24 frames.
"""

import pytest
from perception_scenes import box_mesh, box_surface, iou_best, render_room, table_meshes

from backend.box_iou import box_iou_3d
from backend.perception import perceive


def _owner(instances, gt_box):
    return max(instances.objects, key=lambda o: box_iou_3d(o.obb, gt_box), default=None)


def test_cabinet_top_is_no_ceiling():
    """No walls and nothing above 1 m: the cabinet's top bounds the cloud from above, like a
    ceiling, but no room is 1 m high."""
    objects = [([box_mesh([0.2, 0.1, 0.5], [1.2, 0.6, 1.0])], [0.6, 0.4, 0.3]),
               ([box_mesh([-0.8, -0.6, 0.2], [0.4, 0.4, 0.4])], [0.2, 0.5, 0.7])]
    capture, gt = render_room(objects, n_frames=12, with_walls=False)
    instances = perceive(capture)
    cabinet = _owner(instances, gt[0])
    assert box_iou_3d(cabinet.obb, gt[0]) > 0.9
    assert cabinet.obb.extents[2] == pytest.approx(1.0, abs=0.03), "the cabinet's top went to the background"
    assert len(instances.objects) == 2


def test_picture_over_a_side_table_stays_off_it():
    """A wall-hung picture 20 cm over a side table: the table comes out alone, and the picture
    (a wall fixture) is background."""
    wall_x = 2.0  # render_room's +X wall
    objects = [(table_meshes([wall_x - 0.3, 0.0], [0.5, 0.5], 0.6), [0.5, 0.35, 0.2]),
               ([box_mesh([wall_x - 0.015, 0.0, 1.15], [0.03, 1.4, 0.7])], [0.2, 0.3, 0.6])]
    capture, gt = render_room(objects, n_frames=16)
    instances = perceive(capture)
    table = _owner(instances, gt[0])
    assert box_iou_3d(table.obb, gt[0]) > 0.7, f"the table's box {table.obb.extents.round(2)} took the picture"
    assert iou_best([o.obb for o in instances.objects], gt[1]) < 0.1


def test_table_top_with_unseen_legs_stands_on_the_floor():
    """Only the top of a side table exists (its legs went unseen): its box reaches the floor."""
    objects = [([box_mesh([0.3, 0.2, 0.58], [0.55, 0.5, 0.04])], [0.5, 0.35, 0.2])]
    capture, _ = render_room(objects, n_frames=10)
    instances = perceive(capture)
    assert len(instances.objects) == 1
    obb = instances.objects[0].obb
    assert obb.center[2] - obb.extents[2] / 2 < 0.03 and obb.extents[2] > 0.55
    assert instances.objects[0].support == "background"


def test_wide_piece_with_eroded_legs_stands_on_the_floor():
    """Dev scan s2: a scan eroded the legs of a table and of chairs, so their tops hung at 0.3-0.6 m,
    boxed from their own bottom (the table top, 18 cm thick, too thick for a board: 0.24 IoU) and scored
    as hanging. A piece that nothing holds, wider than 35 cm and under a metre tall and up, stands on
    unseen legs: its box reaches the floor. A narrow piece hanging high (a lamp's shade) keeps its own."""
    objects = [([box_mesh([0.3, 0.2, 0.66], [1.0, 0.8, 0.18])], [0.5, 0.35, 0.2]),
               ([box_mesh([-1.0, -0.8, 1.4], [0.2, 0.2, 0.2])], [0.2, 0.5, 0.7])]
    capture, gt = render_room(objects, n_frames=16)
    instances = perceive(capture)
    top, shade = _owner(instances, gt[0]), _owner(instances, gt[1])
    assert top.obb.center[2] - top.obb.extents[2] / 2 < 0.03, "the thick top kept its own bottom"
    assert top.support == "background"
    assert shade.obb.center[2] - shade.obb.extents[2] / 2 > 1.25, "the hanging shade's box went to the floor"


def test_shade_over_a_side_table_keeps_its_own_bottom():
    """The unseen-legs rule above must not take a lamp's 40 cm shade whose stem no frame gave, over a
    side table, for a piece standing on the floor: its box would swallow the table. What lies under
    most of its footprint is not the floor it would stand on."""
    objects = [([box_mesh([0.6, 0.3, 0.275], [0.5, 0.5, 0.55])], [0.6, 0.5, 0.3]),
               ([box_mesh([0.6, 0.3, 1.0], [0.4, 0.4, 0.3])], [0.9, 0.9, 0.7])]
    capture, gt = render_room(objects, n_frames=16)
    shade = _owner(perceive(capture), gt[1])
    assert shade.obb.center[2] - shade.obb.extents[2] / 2 > 0.75, "its box went down to the floor"


def test_shelf_item_one_frame_saw_is_an_object():
    """Dev sparse s3: a box deep in a shelf was seen by one frame only, so the fusion's two-view
    filter left nothing of it. On clean depth those voxels come back: the box is an object of its
    own, not a piece of the shelf, while single-view specks and a stray surface one frame saw
    hanging in mid-air (dev cluttered s2: a 2.9 m sheet at 1.2 m) make nothing."""
    import numpy as np

    from backend.capture.observations import FusedCloud
    from backend.geometry import OBB
    from backend.perception.pipeline import perceive_cloud

    def cloud(parts, views):
        points = np.concatenate([p for p, _ in parts])
        normals = np.concatenate([n for _, n in parts]).astype(np.float32)
        n = len(points)
        return FusedCloud(points, np.full((n, 3), 0.6, np.float32), normals, np.zeros(n, np.int32),
                          np.zeros((n, 2), np.int32), np.full(n, views, np.int32), 0.02)

    shelf = [box_surface([-2, -2, 0], [2, 2, 0], "+z")]  # the floor
    shelf += [box_surface([x, 0, 0], [x + 0.02, 0.3, 1.2], "-x +x") for x in (-0.4, 0.38)]  # side panels
    shelf += [box_surface([-0.38, 0, z], [0.38, 0.3, z + 0.02], "+z -z -y") for z in (0.05, 0.45, 0.85, 1.18)]
    shelf += [box_surface([-0.38, 0.3, 0], [0.38, 0.32, 1.2], "-y")]  # the back
    item_lo, item_hi = np.array([-0.1, 0.05, 0.47]), np.array([0.06, 0.18, 0.66])
    item = [box_surface(item_lo, item_hi, "-y +z -x")]
    specks = np.random.default_rng(0).uniform([-1.5, -1.5, 0.3], [1.5, -0.5, 2.0], (40, 3))
    stray = box_surface([-1.6, -1.6, 1.4], [-0.6, -1.0, 2.0], "+y -z +x")
    single = cloud(item + [(specks, np.tile([0.0, 0.0, 1.0], (40, 1))), stray], 1)
    truth = OBB.from_yaw((item_lo + item_hi) / 2 - [0, 0, 0.005], 0.0, item_hi - item_lo + [0, 0, 0.01])

    without = perceive_cloud(cloud(shelf, 2))
    assert max((box_iou_3d(o.obb, truth) for o in without.objects), default=0) < 0.1
    found = perceive_cloud(cloud(shelf, 2), single_view=single)
    assert len(found.objects) == 2, [o.obb.extents.round(2) for o in found.objects]
    item_box = _owner(found, truth).obb
    assert box_iou_3d(item_box, truth) > 0.5
    assert np.allclose(item_box.center, truth.center, atol=0.05)


@pytest.mark.parametrize("mug_lo, mug_hi", [
    ([-0.05, 0.1, 0.47], [0.05, 0.2, 0.57]),  # a mug
    ([-0.12, 0.1, 0.47], [0.12, 0.22, 0.53]),  # a flat box, 24 x 12 x 6 cm
], ids=["mug", "flat_box"])
def test_mug_on_a_shelf_board_rests_on_the_shelf(mug_lo, mug_hi):
    """Dev one-sided s0: a mug on a shelf's middle board, seen by 40 frames, came out as its own
    segment but was scored as hanging in mid-air and left out: only what lies wholly below an item
    could hold it, and the shelf's sides rise past the mug. The board at its foot holds it. So it does
    a flat box (dev one-sided s0 and s2, sparse s2: three such boxes were left hanging)."""
    import numpy as np

    from backend.perception.config import PerceptionConfig
    from backend.perception.support import find_supports

    shelf = [box_surface([x, 0, 0], [x + 0.02, 0.3, 1.2], "-x +x") for x in (-0.4, 0.38)]  # side panels
    shelf += [box_surface([-0.38, 0, z], [0.38, 0.3, z + 0.02], "+z -z -y") for z in (0.05, 0.45, 0.85, 1.18)]
    shelf += [box_surface([-0.38, 0.3, 0], [0.38, 0.32, 1.2], "-y")]  # the back
    mug_lo, mug_hi = np.array(mug_lo), np.array(mug_hi)
    mug = box_surface(mug_lo, mug_hi, "+z -x +x -y +y")
    points = np.concatenate([p for p, _ in shelf] + [mug[0]])
    normals = np.concatenate([n for _, n in shelf] + [mug[1]])
    labels = np.r_[np.zeros(len(points) - len(mug[0]), int), np.ones(len(mug[0]), int)]
    hidden = (np.all((points[:, :2] > mug_lo[:2]) & (points[:, :2] < mug_hi[:2]), axis=1)
              & (np.abs(points[:, 2] - 0.47) < 0.005) & (labels == 0))  # the board under the mug, out of sight
    supports, bottoms = find_supports(points[~hidden], normals[~hidden], labels[~hidden], 0.0, PerceptionConfig())
    assert supports == [None, 0], "the mug on the shelf's board was left hanging"
    assert abs(bottoms[1] - 0.47) < 0.02


def test_narrow_box_between_shelf_boards_is_no_leg():
    """Dev one-sided s2: a narrow box on a shelf's board, 8 cm under the next board, was joined to the
    shelf as a leg under its table top. A leg's foot is not on an upward board of what it holds up."""
    import numpy as np

    from backend.perception.config import PerceptionConfig
    from backend.perception.support import merge_parts

    shelf = [box_surface([x, 0, 0], [x + 0.02, 0.3, 1.2], "-x +x") for x in (-0.4, 0.38)]  # side panels
    shelf += [box_surface([-0.38, 0, z], [0.38, 0.3, z + 0.02], "+z -y") for z in (0.05, 0.45, 0.65, 1.0)]
    shelf += [box_surface([-0.38, 0.3, 0], [0.38, 0.32, 1.2], "-y")]  # the back
    item = box_surface([-0.1, 0.1, 0.47], [0.1, 0.18, 0.57], "+z -x +x -y +y")
    points = np.concatenate([p for p, _ in shelf] + [item[0]])
    normals = np.concatenate([n for _, n in shelf] + [item[1]])
    labels = np.r_[np.zeros(len(points) - len(item[0]), int), np.ones(len(item[0]), int)]
    merged = merge_parts(points, normals, labels, 0.0, PerceptionConfig())
    assert len(np.unique(merged)) == 2, "the box on the shelf's board joined the shelf"


def test_upright_slab_is_no_small_item():
    """Dev noisy s0 and s3, scan s0: a chair's arm or back rail (26 x 8 x 21 cm) cut from its chair
    and resting on the seat came out as an item held by the chair. A long upright slab is no item a
    board holds; a flat piece of the same footprint (a book, a flat box) is."""
    from backend.geometry import OBB
    from backend.perception.support import small_item

    assert not small_item(OBB.from_yaw([0, 0, 0.6], 0.0, [0.26, 0.08, 0.21]), 400, 0.02)
    assert small_item(OBB.from_yaw([0, 0, 0.6], 0.0, [0.26, 0.08, 0.06]), 400, 0.02)


def test_shade_on_a_stem_left_out_takes_the_stem_in():
    """Dev scan s2: a lamp's shade rested on its stem, which the crease cut left apart and scored as a
    pole that cannot stand; the shade alone hung 1.3 m up. The shade takes its stem in, down to its foot."""
    import numpy as np

    from backend.perception import PerceptionConfig
    from backend.perception.boxes import fit_yaw_box
    from backend.perception.pipeline import take_in_stems

    rng = np.random.default_rng(0)
    shade = rng.uniform([0.0, 0.0, 1.34], [0.33, 0.29, 1.57], (400, 3))
    stem = rng.uniform([0.15, 0.14, 0.3], [0.18, 0.16, 1.3], (200, 3))
    points = np.vstack([shade, stem])
    members = [np.arange(400), np.arange(400, 600)]
    boxes = [fit_yaw_box(points[m]) for m in members]
    supports, bottoms = [1, None], [1.34, 0.3]
    take_in_stems(np.array([0]), supports, bottoms, boxes, members, points, PerceptionConfig())
    assert len(members[0]) == 600 and supports == [None, None]
    bottom = boxes[0].center[2] - boxes[0].extents[2] / 2
    assert bottom == pytest.approx(0.3, abs=0.02) and boxes[0].extents[2] == pytest.approx(1.27, abs=0.03)
    # a reviewer's finds: a slab (a panel 1.2 m wide) is no stem, and two shades on one pole do not both take it
    slab = rng.uniform([-0.45, 0.13, 0.3], [0.75, 0.17, 1.3], (200, 3))
    points = np.vstack([shade, slab])
    members = [np.arange(400), np.arange(400, 600)]
    boxes = [fit_yaw_box(points[m]) for m in members]
    supports = [1, None]
    take_in_stems(np.array([0]), supports, [1.34, 0.3], boxes, members, points, PerceptionConfig())
    assert len(members[0]) == 400 and supports == [1, None]
    other = shade + [0.0, 0.0, 0.3]
    points = np.vstack([shade, stem, other])
    members = [np.arange(400), np.arange(400, 600), np.arange(600, 1000)]
    boxes = [fit_yaw_box(points[m]) for m in members]
    supports = [1, None, 1]
    take_in_stems(np.array([0, 2]), supports, [1.34, 0.3, 1.64], boxes, members, points, PerceptionConfig())
    assert (len(members[0]), len(members[2])) == (600, 400)


def test_foot_block_under_a_chair_leg_is_no_item_on_a_bottom_board():
    """Dev noisy s0: the foot blocks of a chair's legs, cut apart and standing inside the chair's box,
    were taken for items on a shelf's bottom board (held, so scored as items). A mug on a shelf's bottom
    board stands clear of the shelf; a foot block touches the leg over it."""
    import numpy as np

    from backend.perception.boxes import fit_yaw_box
    from backend.perception.support import on_bottom_board

    legs = [box_surface([x, y, 0.1], [x + 0.03, y + 0.03, 0.45], "-x +x -y +y") for x in (0, 0.47) for y in (0, 0.47)]
    chair = np.concatenate([p for p, _ in legs] + [box_surface([0, 0, 0.45], [0.5, 0.5, 0.48], "+z")[0],
                                                   box_surface([0, 0.47, 0.48], [0.5, 0.5, 1.0], "-y")[0]])
    foot = box_surface([-0.03, -0.03, 0.0], [0.07, 0.06, 0.1], "+z -x +x -y +y")[0]
    shelf = np.concatenate([box_surface([x, 0, 0], [x + 0.02, 0.3, 1.2], "-x +x")[0] for x in (-0.4, 0.38)]
                           + [box_surface([-0.38, 0, z], [0.38, 0.3, z + 0.02], "+z")[0] for z in (0.45, 0.85)])
    mug = box_surface([-0.05, 0.1, 0.0], [0.05, 0.2, 0.1], "+z -x +x -y +y")[0]
    for holder, item, expected in ((chair, foot, False), (shelf, mug, True)):
        points = np.concatenate([holder, item])
        members = [np.arange(len(holder)), np.arange(len(holder), len(points))]
        boxes = [fit_yaw_box(points[m], 0.0) for m in members]
        assert on_bottom_board(1, boxes, members, points, 0.02, 0.05) == expected
