"""Stray Scanner (iPhone LiDAR) exports: ``rgb.mp4``, ``depth/NNNNNN.png`` (millimetres, 256x192),
``confidence/NNNNNN.png`` (0 low, 1 medium, 2 high), ``odometry.csv`` (``timestamp, frame, x, y, z,
qx, qy, qz, qw`` camera-to-world in ARKit camera axes: x right, y up, z backward, converted to
OpenCV here) and ``camera_matrix.csv`` (3x3 K of the full-resolution video).

Frames are loaded at the depth resolution: the video frame is resampled down to the depth size and
K is scaled with it, so no depth is invented by upsampling. Depth pixels whose confidence is below
``CaptureConfig.min_confidence`` (default 2, high only) are dropped.
"""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import GL_TO_CV, matrix_file, pose_from_quaternion, read_text
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "stray"
DEPTH_SCALE = 1000.0
COLUMNS = ("timestamp", "frame", "x", "y", "z", "qx", "qy", "qz", "qw")


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "odometry.csv").is_file() and (path / "rgb.mp4").is_file()


def _odometry(path: Path) -> np.ndarray:
    lines = [line for line in read_text(path, "odometry").splitlines() if line.strip()]
    header = [c.strip() for c in lines[0].split(",")] if lines else []
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise Fire3DError(f"{path} has no column(s) {', '.join(missing)} in its header line: "
                          f"expected {', '.join(COLUMNS)}.")
    cols = [header.index(c) for c in COLUMNS]
    rows = []
    for lineno, line in enumerate(lines[1:], 2):
        parts = line.split(",")
        try:
            rows.append([float(parts[c]) for c in cols])
        except (ValueError, IndexError):
            raise Fire3DError(f"{path} line {lineno} is not a row of numbers: {line[:60]!r}. "
                              "The file is truncated or corrupt; re-export it.") from None
    if not rows:
        raise Fire3DError(f"{path} lists no poses.")
    return np.asarray(rows)


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    odometry = _odometry(path / "odometry.csv")
    K = matrix_file(path / "camera_matrix.csv", (3, 3), "camera matrix")
    poses = pose_from_quaternion(odometry[:, 2:5], odometry[:, 5:9]) @ GL_TO_CV
    has_confidence = (path / "confidence").is_dir()
    frames = []
    for row, pose in zip(odometry, poses):
        if not np.isfinite(row[1]) or row[1] != int(row[1]) or row[1] < 0:
            raise Fire3DError(f"{path / 'odometry.csv'}: frame number {row[1]} is not a whole number: "
                              "the file is corrupt; re-export it.")
        index = int(row[1])
        frames.append(FrameSource(
            rgb_path=path / "rgb.mp4", rgb_index=index,
            depth_path=path / "depth" / f"{index:06d}.png",
            confidence_path=path / "confidence" / f"{index:06d}.png" if has_confidence else None,
            K=K, T_world_cam=pose, timestamp=float(row[0]),
            resize_rgb_to_depth=True, K_scales_with_rgb=True,
        ))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
