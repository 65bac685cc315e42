"""Metric scale for a structure-from-motion reconstruction, which has none of its own.

By default the cameras are assumed to be held ``camera_height`` metres above the floor (the
levelling's floor plane, found in the estimated depth). A hand-held camera is anywhere from
1.2 to 1.7 m, so that prior alone is good to about ±17 %. A table or desk top seen above the
floor is metric by nature (0.70–0.78 m almost everywhere, ±5 %), so when one is found at a
height the camera prior finds plausible, the two are combined, the table weighing most
(source ``table_height``). When the floor is out of sight and the lowest large plane is a table
top (photos aimed down at a table), the cameras are taken to be ``camera_height`` above the
floor, that is one table height less above the table. A known distance between two points
replaces all that, and a user factor multiplies whichever was used.
"""

import logging
from dataclasses import dataclass

import numpy as np

from backend.capture.leveling import TABLE_HEIGHT, FloorEstimate, LevelingOptions, estimate_floor
from backend.capture.rgb.config import EstimateConfig
from backend.errors import Fire3DError

log = logging.getLogger("backend.capture")

TABLE_SIGMA = 0.05
"""Relative spread of table heights, as the standard deviation of the log scale it gives."""
CAMERA_SIGMA = 0.15
"""Relative spread of hand-held camera heights about the prior (1.2–1.7 m about 1.45 m)."""
TABLE_PRIOR_TOLERANCE = 0.2
"""A table top is looked for where the camera prior puts it within this share of :data:`TABLE_HEIGHT` (0.62–0.93
m under the prior's scale, cameras at 1.2–1.8 m): lower surfaces are seats and coffee tables, higher ones
counters, shelves and cabinets, whose heights say little about the scale."""
MIN_TABLE_AREA = 0.08
"""Square metres (under the camera prior's scale) of up-facing points at one height for a table top; stereo
gives a table's top only in part."""


@dataclass
class TableTop:
    """The largest horizontal surface found at a table's height above the floor, in capture units."""

    height: float
    """Above the floor."""
    area: float
    """Of its up-facing points (capture units squared)."""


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


def find_table_top(capture, up: np.ndarray, floor_height: float, units_per_metre: float) -> TableTop | None:
    """The largest up-facing surface at a table's height (:data:`TABLE_PRIOR_TOLERANCE`) above the floor, or None.

    ``units_per_metre``: the camera prior's guess, for the search window, the area threshold and the voxels."""
    from backend.capture.observations import fuse_point_cloud

    voxel = 0.03 * units_per_metre
    # Every 4th pixel, so neighbours of a table top seen at a slant differ by up to 15 % in depth.
    cloud = fuse_point_cloud(capture, voxel_size=voxel, stride=4, max_depth_jump=0.15)
    facing_up = cloud.normals @ up > np.cos(np.radians(15))
    heights = cloud.points[facing_up] @ up - floor_height
    lo, hi = (TABLE_HEIGHT / (1 + sign * TABLE_PRIOR_TOLERANCE) * units_per_metre for sign in (1, -1))
    heights = heights[(heights > lo) & (heights < hi)]
    if len(heights) == 0:
        return None
    # Up-facing points per 1 cm of height, summed over ±2 cm (a table top's points and its noise).
    bin_width = 0.01 * units_per_metre
    counts, edges = np.histogram(heights, np.arange(lo, hi + bin_width, bin_width))
    summed = np.convolve(counts, np.ones(5), mode="same")
    peak = int(np.argmax(summed))
    area = float(summed[peak]) * voxel ** 2
    if area < MIN_TABLE_AREA * units_per_metre ** 2:
        return None
    near = (heights >= edges[peak] - 2 * bin_width) & (heights < edges[peak] + 3 * bin_width)  # the summed bins
    top = TableTop(float(np.median(heights[near])), area)
    log.debug("table top at %.3f (%.2f m under the camera prior), %.2f m² under it", top.height,
              top.height / units_per_metre, area / units_per_metre ** 2)
    return top


def camera_height_scale(capture, camera_height: float, floor: FloorEstimate) -> tuple[float, dict]:
    """(metres per capture unit, the ``estimated["scale"]`` details) from the cameras' median height above
    ``floor`` (the capture's, :func:`~backend.capture.leveling.estimate_floor`), refined by a table top's height
    when one is seen (see the module docstring)."""
    centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    info = {"camera_height_m": camera_height, "floor_plane_found": floor.from_floor_plane, "floor": floor.surface}
    if floor.surface == "table_top":
        # Photos aimed down at a table: the cameras stand camera_height above a floor one table height below it.
        above = float(np.median(centres @ floor.up - floor.surface_height))
        metres_above = max(camera_height - LevelingOptions().support_height, 0.1)
        log.warning("%s: no floor was seen (the lowest large surface has things below it: a table top seen from "
                    "above); the metric scale assumes the cameras %.2f m above it, and the floor %.2f m below it. "
                    "Give --known-distance (two points and their distance in metres) for an exact scale.",
                    capture.source, metres_above, LevelingOptions().support_height)
        return metres_above / above, {"source": "camera_height", **info}
    median = float(np.median(centres @ floor.up - floor.height))
    if median <= 1e-6:
        raise Fire3DError(f"{capture.source}: the estimated floor lies above the cameras, so the metric scale "
                          "cannot be taken from the camera height: give --known-distance or --scale.")
    if not floor.from_floor_plane:
        log.warning("%s: no floor plane was found; the metric scale assumes the lowest points seen are the floor "
                    "(give --known-distance for an exact scale).", capture.source)
        return camera_height / median, {"source": "camera_height", **info}
    prior = camera_height / median
    table = find_table_top(capture, floor.up, floor.height, 1.0 / prior)
    if table is None:
        return prior, {"source": "camera_height", **info}
    from_table = TABLE_HEIGHT / table.height
    # Inverse-variance mean of the two log scales: the table's spread is a third of the camera's.
    w_table, w_camera = TABLE_SIGMA ** -2, CAMERA_SIGMA ** -2
    factor = float(np.exp((w_table * np.log(from_table) + w_camera * np.log(prior)) / (w_table + w_camera)))
    return factor, {"source": "table_height", **info, "table_height_m": TABLE_HEIGHT,
                    "table_top_m": round(table.height * factor, 3),
                    "camera_height_estimated_m": round(median * factor, 3)}


def metric_scale(capture, config: EstimateConfig, from_tracking: bool = False,
                 floor: FloorEstimate | None = None) -> tuple[float, dict]:
    """(factor to multiply every length of ``capture`` by, DESIGN.md ``estimated["scale"]`` block).

    ``from_tracking``: the poses came from a camera track whose scale the user set in metres (Blender's Set
    Scale), which is kept as it is. ``floor``: the capture's floor when already estimated (else it is here)."""
    if from_tracking:
        factor, info = 1.0, {"source": "tracking"}
    else:
        factor, info = camera_height_scale(capture, config.camera_height, floor or estimate_floor(capture))
    if config.known_distance:
        a, b, metres = parse_known_distance(config.known_distance)
        factor *= metres / float(np.linalg.norm(a - b))
        info = {"source": "known_distance", "known_distance": config.known_distance}
    if config.scale != 1.0:
        factor *= config.scale
        info = {**info, "source": "user", "user_factor": config.scale}
    info["factor"] = factor
    return factor, info
