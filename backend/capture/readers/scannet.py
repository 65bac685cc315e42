"""ScanNet frames as exported by its SensReader: ``color/ depth/ pose/ intrinsic/``.

``color/N.jpg`` (1296x968), ``depth/N.png`` (640x480, millimetres), ``pose/N.txt`` (4x4
camera-to-world, OpenCV axes), ``intrinsic/intrinsic_depth.txt`` (4x4). ScanNet's colour and depth
differ in size, so colour is resampled to the depth size and the depth intrinsics are used for both.
Frames whose pose is not finite (ScanNet writes ``-inf`` where tracking failed) are dropped with a
warning.
"""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import log, matrix_file, numbered_files
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "scannet"
DEPTH_SCALE = 1000.0


def detect(path: Path) -> bool:
    return path.is_dir() and all((path / n).is_dir() for n in ("color", "depth", "pose", "intrinsic"))


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    K_path = path / "intrinsic" / "intrinsic_depth.txt"
    if not K_path.is_file():
        raise Fire3DError(f"{K_path} is missing: export the intrinsics with ScanNet's SensReader "
                          "(--export_intrinsics).")
    K = matrix_file(K_path, (3, 3), "depth camera intrinsics")
    colors = numbered_files(path / "color", "*.jpg") or numbered_files(path / "color", "*.png")
    frames, dropped = [], 0
    for color in colors:
        stem = color.stem
        pose = matrix_file(path / "pose" / f"{stem}.txt", (4, 4), "camera-to-world pose")
        if not np.all(np.isfinite(pose)):
            dropped += 1
            continue
        frames.append(FrameSource(rgb_path=color, depth_path=path / "depth" / f"{stem}.png", K=K, T_world_cam=pose,
                                  resize_rgb_to_depth=True, K_scales_with_rgb=False))
    if dropped:
        log.warning("%s: dropped %d of %d frames whose pose is not finite (ScanNet tracking failures)",
                    path / "pose", dropped, len(colors))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
