"""Multi-view stereo choices that decide which pixels get depth (``backend.capture.rgb.stereo``).

Each test builds the situation it pins with a handful of cameras looking down +z: sparse points on a
far wall and on a near object, textured planes rendered into grey images.
"""

import numpy as np

from backend.capture.rgb import stereo

K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])


def test_sweep_reaches_a_near_object_this_frame_has_no_features_on():
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-2, 2, 300), np.full(300, 5.0)])
    near = np.column_stack([rng.uniform(-0.2, 0.2, 40), rng.uniform(-0.2, 0.2, 40), np.full(40, 0.8)])
    behind = np.column_stack([rng.uniform(-0.2, 0.2, 40), rng.uniform(-0.2, 0.2, 40), np.full(40, -0.5)])
    beside = np.column_stack([np.full(40, 3.0), rng.uniform(-0.2, 0.2, 40), np.full(40, 0.3)])  # out of view
    points = np.vstack([wall, near, behind, beside])
    observed = np.arange(300)  # this frame matched only wall features; others triangulated the object
    near_end, far_end = stereo.sweep_range(points, observed, K, np.eye(4), 160, 120)
    assert 0.3 < near_end < 0.8  # not the 3 m the wall alone gives, nor pulled in by points out of view
    assert 5.0 < far_end < 10.0
