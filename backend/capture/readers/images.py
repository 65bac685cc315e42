"""A plain folder of photos (no depth, no poses): read, validated and keyframe-subsampled.

The images are the folder's own image files, or those of its ``images/`` subfolder, in name order.
Sharp, distinct keyframes are chosen by the loader (:func:`backend.capture.source.select_keyframes`);
their poses, intrinsics and depth are then estimated (:mod:`backend.capture.rgb`).
"""

from pathlib import Path

from backend.capture.image_io import RGB_SUFFIXES
from backend.capture.readers.common import numbered_files
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "images"


def _image_files(path: Path) -> list[Path]:
    for folder in (path, path / "images"):
        if folder.is_dir():
            files = [p for p in numbered_files(folder, "*") if p.is_file() and p.suffix.lower() in RGB_SUFFIXES]
            if files:
                return files
    return []


def detect(path: Path) -> bool:
    return (path.is_file() and path.suffix.lower() in RGB_SUFFIXES) or (path.is_dir() and bool(_image_files(path)))


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    files = [path] if path.is_file() else _image_files(path)
    if not files:
        raise Fire3DError(f"{path} holds no images ({', '.join(RGB_SUFFIXES)}).")
    return CaptureSource(root=path, format=NAME, frames=[FrameSource(rgb_path=p) for p in files], keyframes=True)
