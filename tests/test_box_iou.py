"""Yaw-box 3D IoU and VOC AP against hand-computed cases."""

import numpy as np
import pytest

from backend.box_iou import box_iou_3d, clip_convex, footprint, polygon_area
from backend.eval.perception import average_precision, match_boxes
from backend.geometry import OBB


def cube(x=0.0, y=0.0, z=0.5, yaw=0.0, size=(1.0, 1.0, 1.0)):
    return OBB.from_yaw([x, y, z], yaw, size)


def test_identical_and_disjoint_boxes():
    assert box_iou_3d(cube(), cube()) == pytest.approx(1.0)
    assert box_iou_3d(cube(), cube(x=3.0)) == 0.0
    assert box_iou_3d(cube(), cube(z=2.0)) == 0.0  # same footprint, stacked apart


def test_half_shifted_cube_is_one_third():
    # overlap 0.5 m³, union 1.5 m³
    assert box_iou_3d(cube(), cube(x=0.5)) == pytest.approx(1 / 3)
    assert box_iou_3d(cube(), cube(z=1.0)) == pytest.approx(1 / 3)


def test_square_rotated_45_degrees():
    # Two unit squares about one centre, one turned 45°: the overlap is a regular octagon of
    # area 2(√2 − 1); the union is 2 − that.
    octagon = 2 * (np.sqrt(2) - 1)
    assert box_iou_3d(cube(), cube(yaw=np.pi / 4)) == pytest.approx(octagon / (2 - octagon), abs=1e-9)


def test_yaw_symmetry_and_nested_box():
    # A 1×2 box turned 90° is the same solid as a 2×1 box.
    assert box_iou_3d(cube(size=(1, 2, 1)), cube(yaw=np.pi / 2, size=(2, 1, 1))) == pytest.approx(1.0)
    # A small box inside a large one: IoU is the volume ratio.
    assert box_iou_3d(cube(size=(2, 2, 2), z=1.0), cube(size=(1, 1, 1), z=0.5)) == pytest.approx(1 / 8)


def test_clip_keeps_counter_clockwise_area():
    a = footprint(cube())
    assert polygon_area(a) == pytest.approx(1.0)
    assert polygon_area(clip_convex(a, footprint(cube(x=0.5, y=0.5)))) == pytest.approx(0.25)


def test_voc_all_point_ap_hand_computed():
    # Ranked: TP, FP, TP, FP with 3 objects. Precision envelope 1 up to recall 1/3, then 2/3
    # up to recall 2/3: AP = 1/3 · 1 + 1/3 · 2/3.
    scores = np.array([0.6, 0.9, 0.7, 0.8])
    tp = np.array([False, True, True, False])
    assert average_precision(scores, tp, 3) == pytest.approx(1 / 3 + 2 / 9)
    assert average_precision(np.array([0.5]), np.array([True]), 1) == pytest.approx(1.0)
    assert average_precision(np.zeros(0), np.zeros(0, bool), 2) == 0.0


def test_matching_counts_a_duplicate_as_false_positive():
    gt = [cube(), cube(x=3.0)]
    pred = [cube(x=0.05), cube(x=0.1), cube(x=3.0, yaw=0.1)]
    tp = match_boxes(pred, np.array([0.9, 0.8, 0.7]), gt, 0.5)
    assert tp.tolist() == [True, False, True]
    assert average_precision(np.array([0.9, 0.8, 0.7]), tp, 2) == pytest.approx(0.5 + 0.5 * 2 / 3)
