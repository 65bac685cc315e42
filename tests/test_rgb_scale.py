"""Metric scale of RGB-only captures from scene cues: the camera height prior, a table top, the floor out of sight.

The rooms are rendered with exact depth (``raycast_room``) and then shrunk by an unknown factor, as structure from
motion leaves them, so only the scale estimate can bring back metres.
"""

import numpy as np
from raycast_room import RaycastRoom, intrinsics

from backend.capture.rgb.config import EstimateConfig
from backend.capture.rgb.scale import metric_scale
from backend.capture.types import Capture
from backend.geometry import look_at

SFM_UNITS = 0.37
"""Capture units per metre of the shrunk rooms."""
FLOOR = ((-2.5, -2.5, -0.1), (2.5, 2.5, 0.0))


def _shrunk_capture(boxes, eye_height: float, target=(0.0, 0.0, 0.5), radius: float = 1.5) -> Capture:
    scene = RaycastRoom(boxes)
    K = intrinsics(128, 96)
    frames = []
    for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        frame = scene.render(look_at((radius * np.cos(a), radius * np.sin(a), eye_height), target), K, 128, 96)
        frame.T_world_cam[:3, 3] *= SFM_UNITS
        frame.depth = frame.depth * SFM_UNITS
        frames.append(frame)
    return Capture(frames=frames, source="shrunk-room")


def _error(factor: float) -> float:
    return abs(factor * SFM_UNITS - 1.0)


def test_a_table_top_corrects_a_camera_held_lower_than_the_prior():
    # Cameras at 1.2 m: the 1.45 m camera prior alone is 21 % off; the 0.74 m table top brings it within 5 %.
    table = ((-0.6, -0.4, 0.70), (0.6, 0.4, 0.74))
    factor, info = metric_scale(_shrunk_capture([FLOOR, table], 1.2), EstimateConfig())
    assert info["source"] == "table_height" and info["floor"] == "floor"
    assert _error(factor) < 0.05
    assert abs(info["camera_height_estimated_m"] - 1.2) < 0.06 and abs(info["table_top_m"] - 0.74) < 0.04

    factor, info = metric_scale(_shrunk_capture([FLOOR], 1.2), EstimateConfig())
    assert info["source"] == "camera_height" and 0.15 < _error(factor) < 0.25  # the prior alone


def test_a_seat_high_surface_is_not_taken_for_a_table():
    # A 0.45 m coffee table under cameras at the prior's height: no table cue, the camera prior stands.
    coffee_table = ((-0.6, -0.4, 0.41), (0.6, 0.4, 0.45))
    factor, info = metric_scale(_shrunk_capture([FLOOR, coffee_table], 1.45), EstimateConfig())
    assert info["source"] == "camera_height"
    assert _error(factor) < 0.03


def test_photos_aimed_down_at_a_table_take_the_cameras_a_table_height_less_above_it():
    # No floor in sight; chair seats and a low cupboard stand lower than the table top. Cameras 0.71 m above
    # the top (1.45 m above a floor 0.74 m below it).
    boxes = [((-0.8, -0.5, 0.70), (0.8, 0.5, 0.74)),
             ((-1.3, -0.25, 0.40), (-0.9, 0.25, 0.45)), ((0.9, -0.25, 0.40), (1.3, 0.25, 0.45)),
             ((-1.0, 1.4, 0.0), (1.0, 1.8, 0.6))]
    factor, info = metric_scale(_shrunk_capture(boxes, 0.74 + 0.71, target=(0, 0, 0.7), radius=1.3),
                                EstimateConfig())
    assert info["floor"] == "table_top" and not info["floor_plane_found"]
    assert _error(factor) < 0.03


def test_one_floor_estimate_scales_and_levels_a_table_seen_from_above():
    # The estimate finds the floor once, at its working scale, for both the scale and the levelling: once in
    # metres, the table top stands one table height (0.74 m, not 0.74 working units) above the levelled floor.
    from backend.capture.leveling import estimate_floor, level_capture

    boxes = [((-0.8, -0.5, 0.70), (0.8, 0.5, 0.74)),
             ((-1.3, -0.25, 0.40), (-0.9, 0.25, 0.45)), ((0.9, -0.25, 0.40), (1.3, 0.25, 0.45)),
             ((-1.0, 1.4, 0.0), (1.0, 1.8, 0.6))]
    capture = _shrunk_capture(boxes, 0.74 + 0.71, target=(0, 0, 0.7), radius=1.3)
    floor = estimate_floor(capture)
    factor, info = metric_scale(capture, EstimateConfig(), floor=floor)
    assert info["floor"] == floor.surface == "table_top"
    for f in capture.frames:
        f.T_world_cam[:3, 3] *= factor
        f.depth = f.depth * factor
    levelled = level_capture(capture, floor=floor.in_metres(factor))
    top = levelled.leveling_rotation @ np.array([0.3, 0.2, 0.74]) * factor * SFM_UNITS + levelled.leveling_translation
    assert abs(top[2] - 0.74) < 0.03
    heights = [f.T_world_cam[2, 3] for f in levelled.frames]
    assert abs(np.median(heights) - 1.45) < 0.05
