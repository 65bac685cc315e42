"""Perception keeps articulated furniture whole and still separates touching and stacked objects.

The crease cut used to shatter chairs at their own joints (issue 9): a multi-part ShapeNet chair
and an office swivel chair must each come out as exactly one object, alone and pushed against a
table; two touching boxes and a box on a box stay two. Rooms are 160×120 with 24 frames.
"""

import numpy as np
import pytest
from perception_scenes import box_mesh, iou_best, model_meshes, render_room, table_meshes

from backend.box_iou import box_iou_3d
from backend.eval.synth import furniture
from backend.perception import perceive


def _objects_over(instances, gt_box, min_overlap=0.02):
    """Predicted objects that overlap ``gt_box`` at all (a fragment of it would)."""
    return [o for o in instances.objects if box_iou_3d(o.obb, gt_box) > min_overlap]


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


def _box_surface(lo, hi, step=0.02, faces="all"):
    """Points on a 2 cm grid over an axis-aligned box's faces, with outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    points, normals = [], []
    for axis in range(3):
        for side, at in ((-1, lo[axis]), (1, hi[axis])):
            if faces != "all" and (axis, side) not in faces:
                continue
            u, v = [k for k in range(3) if k != axis]
            gu, gv = np.meshgrid(np.arange(lo[u], hi[u] + 1e-9, step), np.arange(lo[v], hi[v] + 1e-9, step))
            p = np.zeros((gu.size, 3))
            p[:, axis], p[:, u], p[:, v] = at, gu.ravel(), gv.ravel()
            n = np.zeros_like(p)
            n[:, axis] = side
            points.append(p)
            normals.append(n)
    return np.concatenate(points), np.concatenate(normals)


def test_legless_seat_beside_a_table_stays_apart():
    """Dev scan split: a scan eroded an armchair's legs, so its seat floats 35 cm up, and the top of
    a table pushed against it rests on the seat's edge. The seat stands on its unseen legs; it
    does not hang off the table, so the two stay apart."""
    from backend.perception.config import PerceptionConfig
    from backend.perception.fragments import merge_fragments

    seat, seat_n = _box_surface([-0.7, -0.3, 0.35], [0.0, 0.3, 0.65], faces=[(0, -1), (0, 1), (1, -1), (1, 1), (2, 1)])
    top, top_n = _box_surface([-0.06, -0.4, 0.66], [1.0, 0.4, 0.70], faces=[(2, 1), (0, -1), (0, 1), (1, -1), (1, 1)])
    keep = ~((seat[:, 2] > 0.64) & (seat[:, 0] > -0.02))  # the top hides most of the seat under it
    points = np.concatenate([seat[keep], top])
    normals = np.concatenate([seat_n[keep], top_n])
    labels = np.r_[np.zeros(keep.sum(), int), np.ones(len(top), int)]
    merged, _ = merge_fragments(points, normals, labels, 0.0, 0.05, PerceptionConfig())
    assert len(np.unique(merged[merged >= 0])) == 2
