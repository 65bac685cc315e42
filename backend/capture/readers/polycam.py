"""Polycam "Raw Data" exports (LiDAR or Room mode with Developer mode on), as documented by Polycam's
``polyform`` project:

``keyframes/images/<t>.jpg`` (or the undistorted ``keyframes/corrected_images/``), one
``keyframes/cameras/<t>.json`` (or the globally optimised ``keyframes/corrected_cameras/``) per frame
with ``fx fy cx cy width height`` of the colour image and the camera-to-world ``t_ij`` (row i, column j;
the last row is omitted) in ARKit's gravity-aligned world (+Y up) and ARKit camera axes (x right, y up,
z backward, converted to OpenCV here), ``keyframes/depth/<t>.png`` (16-bit millimetres, smaller than the
colour image) and ``keyframes/confidence/<t>.png`` (0 low, 127 medium, 255 high). ``<t>`` is the frame's
timestamp in microseconds.

The corrected pair is used when both folders exist, as Polycam recommends. Frames are loaded at the
depth resolution (colour resampled down, K scaled with it); depth whose confidence is below
``CaptureConfig.min_confidence`` is dropped.
"""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import GL_TO_CV, intrinsics, number, read_json
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "polycam"
DEPTH_SCALE = 1000.0
CONFIDENCE_STEP = 127
"""Polycam stores ARKit's low / medium / high confidence as 0 / 127 / 255."""


def _keyframes(path: Path) -> Path:
    return path / "keyframes" if (path / "keyframes").is_dir() else path


def detect(path: Path) -> bool:
    k = _keyframes(path)
    return path.is_dir() and ((k / "cameras").is_dir() or (k / "corrected_cameras").is_dir()) and \
        ((k / "images").is_dir() or (k / "corrected_images").is_dir())


def _camera(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """K of the colour image and the camera-to-world pose (OpenCV axes)."""
    data = read_json(path, "Polycam camera")
    get = {k: number(data.get(k), f"{path} key {k!r}") for k in ("fx", "fy", "cx", "cy")}
    T = np.eye(4)
    for i in range(3):
        for j in range(4):
            T[i, j] = number(data.get(f"t_{i}{j}"), f"{path} key 't_{i}{j}'")
    return intrinsics(get["fx"], get["fy"], get["cx"], get["cy"]), T @ GL_TO_CV


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    k = _keyframes(path)
    corrected = (k / "corrected_cameras").is_dir() and (k / "corrected_images").is_dir()
    cameras = k / ("corrected_cameras" if corrected else "cameras")
    images = k / ("corrected_images" if corrected else "images")
    if not cameras.is_dir():
        raise Fire3DError(f"{cameras} is missing: export the capture from Polycam again with Raw Data.")
    stems = sorted((p.stem for p in cameras.glob("*.json")), key=lambda s: (len(s), s))
    if not stems:
        raise Fire3DError(f"{cameras} holds no camera files: the Raw Data export is incomplete; export it again.")
    has_depth = (k / "depth").is_dir()
    has_confidence = (k / "confidence").is_dir()
    frames = []
    for stem in stems:
        K, pose = _camera(cameras / f"{stem}.json")
        frames.append(FrameSource(
            rgb_path=images / f"{stem}.jpg",
            depth_path=k / "depth" / f"{stem}.png" if has_depth else None,
            confidence_path=k / "confidence" / f"{stem}.png" if has_depth and has_confidence else None,
            confidence_step=CONFIDENCE_STEP, K=K, T_world_cam=pose,
            timestamp=int(stem) * 1e-6 if stem.isdigit() else None,
            resize_rgb_to_depth=True, K_scales_with_rgb=True,
        ))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
