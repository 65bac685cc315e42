"""Perception failure classes of the benchmark's dev split, each pinned on a small ray-cast room (issue 9).

- a cabinet's top, the highest surface a camera that never looks up sees, is no ceiling;
- a picture on the wall over a side table does not join the table;
- a table top whose legs went unseen stands on the floor.
Rooms are 160×120 with 16-24 frames.
"""

import pytest
from perception_scenes import box_mesh, iou_best, render_room, table_meshes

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
