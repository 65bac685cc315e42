"""Capture stage: any supported recording in, validated posed RGB-D frames (+Z up) out."""

from pathlib import Path

from backend.capture.types import Capture, CaptureConfig, Frame
from backend.errors import Fire3DError

__all__ = ["Capture", "CaptureConfig", "Frame", "read_capture"]


def read_capture(path: str | Path, options: CaptureConfig | None = None, job=None) -> Capture:
    """Read, validate and (when ``up`` is unknown and ``options.level``) level a capture.

    RGB-only input (a video, a photo set, a capture folder with neither depth nor poses) gets its poses,
    intrinsics, metric depth and scale estimated first (:mod:`backend.capture.rgb`, ``options.estimate``).
    Raises :class:`backend.errors.Fire3DError` with a message naming the offending file.
    """
    from backend.capture import readers, source, validate

    options = options or CaptureConfig()
    parsed = readers.parse(path, options)
    track = None
    if options.estimate.enabled and options.estimate.camera_track:
        from backend.capture.rgb import track as camera_track

        track = camera_track.read_track(options.estimate.camera_track)
        if any(fs.depth_path is not None or fs.T_world_cam is not None for fs in parsed.frames):
            raise Fire3DError(f"{path} already has depth or camera poses: a camera track is only for RGB-only "
                              "input (a video or photos); leave the camera_track option out.")
        parsed = camera_track.restrict_to_track(parsed, track)  # keyframes are picked among the solved frames
    capture = source.load(parsed, options)
    rgb_only = not any(f.depth is not None or f.T_world_cam is not None for f in capture.frames)
    if options.estimate.enabled and rgb_only:
        from backend.capture.rgb import estimate_capture

        capture = estimate_capture(capture, options.estimate, job, track, options.level)  # levelled too
    validate.validate_capture(capture, options)
    if options.level and capture.up is None and capture.has_depth and capture.has_poses:
        from backend.capture import leveling

        capture = leveling.level_capture(capture)
    return capture
