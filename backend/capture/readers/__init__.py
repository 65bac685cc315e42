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
    "record3d",
    "polycam",
    "scanner3d",
    "seven_scenes",
    "open3d_log",
    "images",
    "video",
]


def _module(name: str):
    """The reader module ``name``; a missing dependency is an error that names it, never a silent skip."""
    try:
        return importlib.import_module(f"backend.capture.readers.{name}")
    except ModuleNotFoundError as exc:
        raise Fire3DError(f"the {name} capture reader cannot load: the Python package {exc.name!r} is missing from "
                          "the backend environment. Run scripts/setup.sh (or Set up backend in Blender) again.",
                          code="setup") from None


def available() -> list[str]:
    return [_module(name).NAME for name in ORDER]


def detect_format(path: Path) -> str:
    for name in ORDER:
        module = _module(name)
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
    if name not in ORDER:
        raise Fire3DError(f"unknown capture format {name!r}: choose one of {', '.join(ORDER)}.")
    return _module(name).parse(path, options)
