"""What the frames saw through, used by perception (issue 9): boxes of objects seen from one side
only reach into the space no camera saw through; objects with nothing seen under them score low.

On the benchmark's dev split a bag standing with its back to a wall came out half as deep as it is
(only its front skin was seen), which cost AP50. A box in the same place, whose lid shows where it
ends, must keep its size. Rooms are 160×120 with 16 frames circling the room.
"""

import numpy as np
from perception_scenes import box_mesh, model_meshes, render_room, table_meshes

from backend.box_iou import box_iou_3d
from backend.eval.synth import furniture
from backend.geometry import OBB
from backend.perception import perceive
from backend.perception.freespace import FreeSpace, seen_under

WALL_X = 2.0  # render_room's +X wall; the cameras circle at most 1.68 m out, so nothing sees behind


def _owner(instances, gt_box):
    return max(instances.objects, key=lambda o: box_iou_3d(o.obb, gt_box), default=None)


def test_bag_seen_from_the_front_gets_its_depth():
    model = furniture.bag(np.random.default_rng(3))
    depth = furniture.centered(model).mesh.extents[1]
    # yaw pi/2 turns the bag's depth (its Y) along X: its back faces the wall, 4 cm from it
    objects = [(model_meshes(model, (WALL_X - 0.04 - depth / 2, 0.3), np.pi / 2), [0.25, 0.3, 0.5])]
    capture, gt = render_room(objects, n_frames=16)
    bag = _owner(perceive(capture), gt[0])
    assert bag is not None
    assert bag.obb.extents[1] > 0.8 * gt[0].extents[1], \
        f"the bag's box is {bag.obb.extents[1]:.2f} m deep, the bag {gt[0].extents[1]:.2f} m"
    assert box_iou_3d(bag.obb, gt[0]) > 0.7


def test_box_whose_lid_was_seen_keeps_its_size():
    """Its back is as unseen as the bag's, but its lid, seen at the benchmark's 320×240, shows
    where it ends; nor does it grow into the wall no camera saw behind it."""
    objects = [([box_mesh([WALL_X - 0.04 - 0.1, 0.3, 0.2], [0.2, 0.4, 0.4])], [0.6, 0.4, 0.3])]
    capture, gt = render_room(objects, n_frames=16, width=320, height=240)
    box = _owner(perceive(capture), gt[0])
    assert box_iou_3d(box.obb, gt[0]) > 0.85
    assert abs(box.obb.extents[1] - 0.2) < 0.03


def test_space_under_a_table_is_seen_under_a_block_not():
    """The score cut for objects above the floor with nothing seen under them (on the dev split the
    visible tops of half-hidden furniture) must not reach a table top: frames see under it between
    its legs; inside a block, none does."""
    objects = [(table_meshes([-0.8, 0.0], [0.9, 0.6], 0.7), [0.5, 0.35, 0.2]),
               ([box_mesh([0.9, 0.2, 0.25], [0.5, 0.5, 0.5])], [0.3, 0.5, 0.4])]
    capture, gt = render_room(objects, n_frames=16)
    free = FreeSpace(capture)
    top = OBB.from_yaw([-0.8, 0.0, 0.68], 0.0, [0.9, 0.6, 0.04])
    over_block = OBB.from_yaw([0.9, 0.2, 0.55], 0.0, [0.5, 0.5, 0.1])
    under_top, under_block = seen_under([top, over_block], 0.0, free, 0.01)
    assert under_top > 0.3
    assert under_block < 0.1
