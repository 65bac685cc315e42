"""7-Scenes and 3DMatch: ``frame-NNNNNN.color.png|jpg``, ``frame-NNNNNN.depth.png`` (millimetres),
``frame-NNNNNN.pose.txt`` (4x4 camera-to-world, OpenCV axes).

Frames are read from the folder itself or from its ``seq-*`` folders in order. Intrinsics come from
``camera-intrinsics.txt`` (3DMatch; in the folder or its parent), else 7-Scenes' Kinect default
585, 585, 320, 240. Depth 65535 means "no reading" in 7-Scenes and is dropped.
"""

from pathlib import Path

from backend.capture.readers.common import find_upwards, intrinsics, matrix_file, numbered_files
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig

NAME = "seven_scenes"
DEPTH_SCALE = 1000.0
DEFAULT_K = (585.0, 585.0, 320.0, 240.0)
INVALID_DEPTH = 65535


def _sequences(path: Path) -> list[Path]:
    if any(path.glob("frame-*.pose.txt")):
        return [path]
    return sorted(p for p in path.glob("seq*") if p.is_dir() and any(p.glob("frame-*.pose.txt")))


def detect(path: Path) -> bool:
    return path.is_dir() and bool(_sequences(path))


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    K_path = find_upwards(path, ("camera-intrinsics.txt",))
    K = matrix_file(K_path, (3, 3), "camera intrinsics") if K_path else intrinsics(*DEFAULT_K)
    frames = []
    for seq in _sequences(path):
        for pose_path in numbered_files(seq, "frame-*.pose.txt"):
            stem = pose_path.name[: -len(".pose.txt")]
            rgb = seq / f"{stem}.color.png"
            if not rgb.is_file() and (seq / f"{stem}.color.jpg").is_file():
                rgb = seq / f"{stem}.color.jpg"
            frames.append(FrameSource(rgb_path=rgb, depth_path=seq / f"{stem}.depth.png", K=K,
                                      T_world_cam=matrix_file(pose_path, (4, 4), "camera-to-world pose"),
                                      depth_invalid_value=INVALID_DEPTH))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
