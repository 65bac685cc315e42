"""Capture format readers. Each module defines:

- ``NAME``: the format's name, as given to ``--format``;
- ``detect(path: Path) -> bool``: cheap check of the folder/file layout;
- ``parse(path: Path, options: CaptureConfig) -> CaptureSource``: parse text files only.

Detection tries readers in ``ORDER``; the first match wins, so more specific layouts come
first.
"""

import importlib
from pathlib import Path

from backend.capture.source import CaptureSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

ORDER = [
    "fire3d",
    "nerfstudio",
    "tum",
    "scannet",
    "replica",
    "stray",
    "seven_scenes",
    "open3d_log",
    "images",
    "video",
]


def _module(name: str):
    return importlib.import_module(f"backend.capture.readers.{name}")


def available() -> list[str]:
    names = []
    for name in ORDER:
        try:
            names.append(_module(name).NAME)
        except ModuleNotFoundError:
            continue
    return names


def detect_format(path: Path) -> str:
    for name in ORDER:
        try:
            module = _module(name)
        except ModuleNotFoundError:
            continue
        if module.detect(path):
            return module.NAME
    raise Fire3DError(
        f"{path}: no supported capture format found. Supported: {', '.join(available())}. "
        "Check the path, or force a reader with --format."
    )


def parse(path: str | Path, options: CaptureConfig) -> CaptureSource:
    path = Path(path)
    if not path.exists():
        raise Fire3DError(f"{path} does not exist: give the path of a capture folder, video or image.")
    name = options.format or detect_format(path)
    by_name = {}
    for n in ORDER:
        try:
            by_name[_module(n).NAME] = _module(n)
        except ModuleNotFoundError:
            continue
    if name not in by_name:
        raise Fire3DError(f"unknown capture format {name!r}: choose one of {', '.join(by_name)}.")
    return by_name[name].parse(path, options)
