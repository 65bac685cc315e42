"""nerfstudio ``transforms.json``: intrinsics global or per frame, OpenGL camera-to-world poses.

``transform_matrix`` uses OpenGL camera axes (x right, y up, z backward); we convert to OpenCV by
right-multiplying diag(1, -1, -1, 1). Depth images (``depth_file_path``) are integer millimetres by
nerfstudio's default; a ``depth_unit_scale_factor`` key (metres per stored unit, nerfstudio's
dataparser setting) overrides that. The world's up direction is unknown (levelling estimates it).
"""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import GL_TO_CV, intrinsics, matrix, number, read_json
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "nerfstudio"
DEFAULT_DEPTH_UNIT = 1e-3


def detect(path: Path) -> bool:
    return (path / "transforms.json").is_file() or (path.name == "transforms.json" and path.is_file())


def _camera(entry: dict, defaults: dict, where: str) -> np.ndarray | None:
    values = {k: entry.get(k, defaults.get(k)) for k in ("fl_x", "fl_y", "cx", "cy")}
    if values["fl_x"] is None:
        return None
    if values["fl_y"] is None:
        values["fl_y"] = values["fl_x"]
    if values["cx"] is None or values["cy"] is None:
        w, h = entry.get("w", defaults.get("w")), entry.get("h", defaults.get("h"))
        if w is None or h is None:
            raise Fire3DError(f"{where} gives fl_x but neither cx/cy nor w/h: add the principal point.")
        values["cx"] = values["cx"] if values["cx"] is not None else number(w, f"{where} w") / 2
        values["cy"] = values["cy"] if values["cy"] is not None else number(h, f"{where} h") / 2
    return intrinsics(*(number(values[k], f"{where} {k}") for k in ("fl_x", "fl_y", "cx", "cy")))


def _image_path(path: Path) -> Path:
    """nerfstudio's Blender-synthetic exports omit the extension (``./train/r_0``)."""
    if path.suffix or path.exists():
        return path
    return next((path.with_suffix(s) for s in (".png", ".jpg", ".jpeg") if path.with_suffix(s).is_file()), path)


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    meta_path = path if path.name == "transforms.json" else path / "transforms.json"
    root = meta_path.parent
    meta = read_json(meta_path, "nerfstudio transforms file")
    frames_meta = meta.get("frames")
    if not isinstance(frames_meta, list):
        raise Fire3DError(f"{meta_path} has no \"frames\" list.")
    unit = number(meta.get("depth_unit_scale_factor", DEFAULT_DEPTH_UNIT), f"{meta_path} depth_unit_scale_factor")
    if unit <= 0:
        raise Fire3DError(f"{meta_path}: depth_unit_scale_factor must be positive (metres per stored unit).")
    frames = []
    for i, fm in enumerate(frames_meta):
        where = f"{meta_path} frame {i}"
        if not isinstance(fm, dict) or not isinstance(fm.get("file_path"), str):
            raise Fire3DError(f"{where} has no \"file_path\".")
        if "transform_matrix" not in fm:
            raise Fire3DError(f"{where} has no \"transform_matrix\" (camera-to-world pose).")
        pose_gl = matrix(fm["transform_matrix"], (4, 4), f"{where} transform_matrix")
        depth = fm.get("depth_file_path")
        frames.append(FrameSource(
            rgb_path=_image_path(root / fm["file_path"]),
            depth_path=root / depth if isinstance(depth, str) else None,
            K=_camera(fm, meta, where),
            T_world_cam=pose_gl @ GL_TO_CV,
        ))
    return CaptureSource(root=root, format=NAME, frames=frames, depth_scale=1.0 / unit)
