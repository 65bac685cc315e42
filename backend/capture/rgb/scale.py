"""Metric scale for a structure-from-motion reconstruction, which has none of its own.

By default the cameras are assumed to be held ``camera_height`` metres above the floor (the
levelling's floor plane, found in the estimated depth); a known distance between two points
replaces that, and a user factor multiplies whichever was used.
"""

import logging

import numpy as np

from backend.capture.rgb.config import EstimateConfig
from backend.errors import Fire3DError

log = logging.getLogger("backend.capture")


def parse_known_distance(text: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``"X1,Y1,Z1,X2,Y2,Z2,METRES"`` as two points and their true distance."""
    try:
        values = [float(v) for v in text.replace(" ", ",").split(",") if v]
    except ValueError:
        values = []
    if len(values) != 7 or values[6] <= 0:
        raise Fire3DError(f"--known-distance {text!r}: give two points and their distance in metres as "
                          "X1,Y1,Z1,X2,Y2,Z2,METRES (the points as they appear in a run with the default scale).")
    a, b = np.array(values[:3]), np.array(values[3:6])
    if np.linalg.norm(a - b) < 1e-6:
        raise Fire3DError(f"--known-distance {text!r}: the two points are the same point.")
    return a, b, values[6]


def camera_height_scale(capture, camera_height: float) -> tuple[float, bool]:
    """(metres per capture unit, whether a floor plane was found) from the cameras' median floor height."""
    from backend.capture.leveling import estimate_floor

    floor = estimate_floor(capture)
    centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    heights = centres @ floor.up - floor.height
    median = float(np.median(heights))
    if median <= 1e-6:
        raise Fire3DError(f"{capture.source}: the estimated floor lies above the cameras, so the metric scale "
                          "cannot be taken from the camera height: give --known-distance or --scale.")
    if not floor.from_floor_plane:
        log.warning("%s: no floor plane was found; the metric scale assumes the lowest points seen are the floor "
                    "(give --known-distance for an exact scale).", capture.source)
    return camera_height / median, floor.from_floor_plane


def metric_scale(capture, config: EstimateConfig, from_tracking: bool = False) -> tuple[float, dict]:
    """(factor to multiply every length of ``capture`` by, DESIGN.md ``estimated["scale"]`` block).

    ``from_tracking``: the poses came from a camera track whose scale the user set in metres (Blender's Set
    Scale), which is kept as it is."""
    if from_tracking:
        factor, info = 1.0, {"source": "tracking"}
    else:
        factor, floor_found = camera_height_scale(capture, config.camera_height)
        info = {"source": "camera_height", "camera_height_m": config.camera_height, "floor_plane_found": floor_found}
    if config.known_distance:
        a, b, metres = parse_known_distance(config.known_distance)
        factor *= metres / float(np.linalg.norm(a - b))
        info = {"source": "known_distance", "known_distance": config.known_distance}
    if config.scale != 1.0:
        factor *= config.scale
        info = {**info, "source": "user", "user_factor": config.scale}
    info["factor"] = factor
    return factor, info
