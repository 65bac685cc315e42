"""Our own capture v1 folder (DESIGN.md): ``capture.json`` + ``rgb/`` + ``depth/`` (+ ``gt/``)."""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import matrix, number, read_json
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "fire3d"
FORMAT = "fire3d-capture"
VERSION = 1


def detect(path: Path) -> bool:
    return (path / "capture.json").is_file() or (path.name == "capture.json" and path.is_file())


def _matrix(value, shape, where: str) -> np.ndarray | None:
    """``common.matrix``, with JSON null (an unknown K or pose) passed through as None."""
    return None if value is None else matrix(value, shape, where)


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    root = path.parent if path.name == "capture.json" else path
    meta_path = root / "capture.json"
    meta = read_json(meta_path, "capture file")
    if meta.get("format") != FORMAT:
        raise Fire3DError(f"{meta_path} is not a FIRE3D capture (expected \"format\": \"{FORMAT}\").")
    if meta.get("version") != VERSION:
        raise Fire3DError(
            f"{meta_path} is capture version {meta.get('version')!r}; this build reads version {VERSION}. "
            "Update FIRE3D or re-export the capture."
        )
    units = meta.get("units", "meters")
    if units not in ("meters", "metres", "m"):
        raise Fire3DError(f"{meta_path}: units {units!r} are not supported; captures are in meters.")
    up = meta.get("up")
    up = None if up is None else _matrix(up, (3,), f"{meta_path} \"up\"")
    if up is not None:
        n = np.linalg.norm(up)
        if not np.isfinite(n) or n < 1e-9:
            raise Fire3DError(f"{meta_path}: \"up\" must be a non-zero vector or null.")
        up = up / n
    depth_scale = number(meta.get("depth_scale", 1000.0), f"{meta_path} depth_scale")
    if depth_scale <= 0:
        raise Fire3DError(f"{meta_path}: depth_scale must be a positive number (value per metre).")
    frames_meta = meta.get("frames")
    if not isinstance(frames_meta, list):
        raise Fire3DError(f"{meta_path} has no \"frames\" list.")
    frames = []
    for i, fm in enumerate(frames_meta):
        where = f"{meta_path} frame {i}"
        if not isinstance(fm, dict) or not isinstance(fm.get("rgb"), str):
            raise Fire3DError(f"{where} has no \"rgb\" file name.")
        depth = fm.get("depth")
        if depth is not None and not isinstance(depth, str):
            raise Fire3DError(f"{where}: \"depth\" must be a file name.")
        timestamp = fm.get("timestamp")
        frames.append(FrameSource(
            rgb_path=root / fm["rgb"],
            depth_path=(root / depth) if depth else None,
            K=_matrix(fm.get("K"), (3, 3), f"{where} K"),
            T_world_cam=_matrix(fm.get("T_world_cam"), (4, 4), f"{where} T_world_cam"),
            timestamp=None if timestamp is None else number(timestamp, f"{where} timestamp"),
            source=fm["source"] if isinstance(fm.get("source"), str) else None,
        ))
    leveling = meta.get("leveling_rotation")
    leveling = np.eye(3) if leveling is None else _matrix(leveling, (3, 3), f"{meta_path} leveling_rotation")
    shift = meta.get("leveling_translation")
    shift = np.zeros(3) if shift is None else _matrix(shift, (3,), f"{meta_path} leveling_translation")
    # RGB-only (no depth, no poses): pick sharp, distinct keyframes like a photo folder.
    rgb_only = not any(f.depth_path is not None or f.T_world_cam is not None for f in frames)
    gt_dir = root / "gt" if (root / "gt" / "scene_gt.json").is_file() else None
    return CaptureSource(root=root, format=NAME, frames=frames, depth_scale=depth_scale, up=up,
                         leveling_rotation=leveling, leveling_translation=shift, gt_dir=gt_dir,
                         estimated=meta["estimated"] if isinstance(meta.get("estimated"), dict) else None,
                         keyframes=rgb_only)
