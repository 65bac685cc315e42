"""Checks a decoded capture must pass before any stage uses it or anything is written.

Each failure is a :class:`Fire3DError` naming the frame's file and the fix. Missing, unreadable,
truncated and oversized images, depth of another size than its colour image, and files outside the
capture are caught earlier, by the loader, as they are decoded.
"""

import numpy as np

from backend.capture.types import Capture, CaptureConfig
from backend.errors import Fire3DError

ROOM_DEPTH_RANGE_M = (0.05, 20.0)
"""Median valid depth outside this range means the depth scale is wrong, not that the room is odd."""
TYPICAL_ROOM_DEPTH_M = 2.0
RIGID_TOLERANCE = 1e-3


def _check_pose(T: np.ndarray, where: str) -> None:
    if not np.all(np.isfinite(T)):
        raise Fire3DError(f"{where}: the camera pose has NaN or infinite entries: fix the trajectory or drop "
                          "the frame.")
    R = T[:3, :3]
    det = float(np.linalg.det(R))
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    if abs(det - 1) > RIGID_TOLERANCE or ortho > RIGID_TOLERANCE or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        kind = "a reflection (det < 0: a left-handed axis flip)" if det < 0 else "not a rotation"
        raise Fire3DError(
            f"{where}: the camera pose is not rigid (det {det:.4f}, orthonormality error {ortho:.2g}; {kind}). "
            "Poses must be camera-to-world rotation + translation in metres, without scale or shear: "
            "re-export the trajectory, or check that the right reader (--format) was used."
        )


def _check_intrinsics(K: np.ndarray, width: int, height: int, where: str) -> None:
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise Fire3DError(f"{where}: intrinsics K must have finite, positive focal lengths (got {K.tolist()}).")
    if not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height):
        raise Fire3DError(
            f"{where}: the principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) lies outside the {width}x{height} image: "
            "the intrinsics belong to another image size; give the intrinsics of these images."
        )


def suggest_depth_scale(current_scale: float, median_m: float) -> float:
    """The power-of-ten ``--depth-scale`` that brings the median depth nearest a room's ~2 m."""
    return float(10.0 ** np.round(np.log10(current_scale * median_m / TYPICAL_ROOM_DEPTH_M)))


def _check_depth_scale(capture: Capture, options: CaptureConfig) -> None:
    samples = [f.depth[::8, ::8][f.depth[::8, ::8] > 0] for f in capture.frames if f.depth is not None]
    valid = np.concatenate(samples) if samples else np.zeros(0)
    if not valid.size:
        return
    median = float(np.median(valid))
    lo, hi = ROOM_DEPTH_RANGE_M
    if lo <= median <= hi:
        return
    scale = options.depth_scale or capture.depth_scale
    suggested = suggest_depth_scale(scale, median)
    first = capture.frames[0]
    raise Fire3DError(
        f"{first.name} and the other frames: median depth is {median:.4g} m with a depth scale of {scale:g} "
        f"stored units per metre, implausible for a room ({lo}-{hi} m). The depth is probably in other units: "
        f"try --depth-scale {suggested:g} (float depth images must already be in metres)."
    )


def validate_capture(capture: Capture, options: CaptureConfig) -> None:
    """Raise a :class:`Fire3DError` for the first problem found; return quietly when the capture is usable."""
    frames = capture.frames
    if len(frames) < max(1, options.min_frames):
        raise Fire3DError(
            f"{capture.source}: {len(frames)} frame(s) after frame selection, but at least {options.min_frames} "
            "are needed: record more views, or lower --stride / raise --max-frames."
        )
    odd = next((f for f in frames if (f.width, f.height) != (frames[0].width, frames[0].height)), None)
    if odd is not None:
        raise Fire3DError(
            f"{odd.name} is {odd.width}x{odd.height} but {frames[0].name} is {frames[0].width}x{frames[0].height}: "
            "the frames of a capture must all have one size. Re-export them at one size, or pass --resize WxH to "
            "resample every frame (and its intrinsics) to that size."
        )
    with_pose = [f.T_world_cam is not None for f in frames]
    if any(with_pose) and not all(with_pose):
        missing = frames[with_pose.index(False)]
        raise Fire3DError(f"{missing.name} has no camera pose while other frames do: give every frame a pose.")
    with_depth = [f.depth is not None for f in frames]
    if any(with_depth) and not all(with_depth):
        missing = frames[with_depth.index(False)]
        raise Fire3DError(f"{missing.name} has no depth image while other frames do: give every frame depth.")
    for frame in frames:
        if frame.K is None and (frame.depth is not None or frame.T_world_cam is not None):
            raise Fire3DError(
                f"{frame.name}: camera intrinsics are missing, and they are needed to place depth in 3D: add the "
                "format's calibration file (e.g. cam_params.json, camera-intrinsics.txt) or \"K\" per frame."
            )
        if frame.K is not None:
            _check_intrinsics(frame.K, frame.width, frame.height, frame.name)
        if frame.T_world_cam is not None:
            _check_pose(frame.T_world_cam, frame.name)
        if frame.depth is not None and not np.any(frame.depth > 0):
            raise Fire3DError(
                f"{frame.name}: its depth image has no valid pixels (all 0/NaN, or all outside "
                "--depth-min/--depth-max): re-export that frame's depth, widen the depth range, or drop the frame."
            )
    _check_depth_scale(capture, options)
