"""Replica as rendered for NICE-SLAM: ``results/frameNNNNNN.jpg``, ``results/depthNNNNNN.png``,
``traj.txt`` (line i = frame i, a row-major 4x4 camera-to-world, OpenCV axes) and ``cam_params.json``
(``{"camera": {w, h, fx, fy, cx, cy, scale}}``, depth = value / scale; Replica uses 6553.5).

``cam_params.json`` is looked for in the scene folder and its parent (NICE-SLAM keeps one for all
scenes). ``traj.txt`` may list more poses than there are images; frames are the images present.
"""

from pathlib import Path

from backend.capture.readers.common import (
    find_upwards,
    frame_number,
    intrinsics,
    number,
    numbered_files,
    read_json,
    table,
)
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "replica"
CAM_PARAMS = "cam_params.json"


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "traj.txt").is_file() and (path / "results").is_dir()


def _camera(path: Path):
    cam_path = find_upwards(path, (CAM_PARAMS,))
    if cam_path is None:
        raise Fire3DError(f"{path / CAM_PARAMS} is missing (also not in {path.parent}): add the camera's "
                          "fx, fy, cx, cy and depth scale as {\"camera\": {\"fx\": .., \"scale\": 6553.5, ...}}.")
    meta = read_json(cam_path, "camera parameters")
    cam = meta.get("camera", meta)
    if not isinstance(cam, dict):
        raise Fire3DError(f"{cam_path} has no \"camera\" object.")
    values = []
    for key in ("fx", "fy", "cx", "cy", "scale"):
        if key not in cam:
            raise Fire3DError(f"{cam_path} has no \"{key}\": add it to the \"camera\" object.")
        values.append(number(cam[key], f"{cam_path} {key}"))
    if values[4] <= 0:
        raise Fire3DError(f"{cam_path}: scale must be positive (stored depth value per metre).")
    return intrinsics(*values[:4]), values[4]


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    K, scale = _camera(path)
    traj_path = path / "traj.txt"
    poses = table(traj_path, "camera trajectory", columns=16).reshape(-1, 4, 4)
    frames = []
    for rgb in numbered_files(path / "results", "frame*.jpg") or numbered_files(path / "results", "frame*.png"):
        i = frame_number(rgb)
        if i >= len(poses):
            raise Fire3DError(f"{rgb} is frame {i} but {traj_path} has only {len(poses)} poses: "
                              "the trajectory is truncated or belongs to another scene.")
        frames.append(FrameSource(rgb_path=rgb, depth_path=path / "results" / f"depth{i:06d}.png", K=K,
                                  T_world_cam=poses[i]))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=scale)
