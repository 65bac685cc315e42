"""A video file (no depth, no poses): frames read, validated and keyframe-subsampled.

Their poses, intrinsics and depth are then estimated (:mod:`backend.capture.rgb`).
"""

from pathlib import Path

from backend.capture import image_io
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "video"


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in image_io.VIDEO_SUFFIXES


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    if not path.is_file():
        raise Fire3DError(f"{path} is not a video file.")
    count = image_io.video_frame_count(path)
    if count <= 0:
        raise Fire3DError(f"{path} reports no frames: the video is empty or corrupt; re-export it as H.264 MP4.")
    frames = [FrameSource(rgb_path=path, rgb_index=i) for i in range(count)]
    return CaptureSource(root=path, format=NAME, frames=frames, keyframes=True)
