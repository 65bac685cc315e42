"""Which keyframes multi-view stereo compares each keyframe with (``stereo.choose_neighbours``).

A walk past a room: ten cameras 20 cm apart along x, all seeing a far wall 5 m away, and a near
object 0.8 m in front of the first three only (as in a cluttered room, where the sparse points are
mostly on the walls). A camera standing exactly where the first one stands sees the same points
without parallax.
"""

import numpy as np

from backend.capture.rgb import stereo


def walk_past_a_room():
    rng = np.random.default_rng(0)
    centres = np.array([[0.2 * i, 0.0, 0.0] for i in range(10)] + [[0.0, 0.0, 0.0]])
    wall = np.column_stack([rng.uniform(-2, 4, 200), rng.uniform(-1, 1, 200), np.full(200, 5.0)])
    near = np.column_stack([rng.uniform(0.0, 0.3, 30), rng.uniform(-0.2, 0.2, 30), np.full(30, 0.8)])
    points = np.vstack([wall, near])
    everything = np.arange(len(points))
    visible = [everything if i in (0, 1, 2, 10) else np.arange(200) for i in range(11)]
    return centres, points, visible


def test_neighbours_are_close_cameras_that_see_the_near_object():
    centres, points, visible = walk_past_a_room()
    neighbours = stereo.choose_neighbours(centres, points, visible, 4)
    # The cameras across the room share as many wall points under a wider angle, but show the near object
    # from another side or not at all: the two cameras beside the first come first.
    assert neighbours[0][:2] == [1, 2]
    assert set(neighbours[0]) == {1, 2, 3, 4}


def test_a_camera_without_parallax_is_no_neighbour():
    centres, points, visible = walk_past_a_room()
    neighbours = stereo.choose_neighbours(centres, points, visible, 4)
    assert 10 not in neighbours[0]
    assert 0 not in neighbours[10]
