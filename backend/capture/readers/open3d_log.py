"""Open3D / Redwood ``.log`` trajectory + Open3D intrinsic JSON + ``color/`` and ``depth/`` folders.

A ``.log`` holds, per frame, a line ``i j k`` (the first number is the frame index) and then four
lines of a 4x4 camera-to-world matrix (OpenCV axes). The intrinsic JSON is Open3D's
``PinholeCameraIntrinsic`` (``intrinsic_matrix`` is 9 numbers, COLUMN-major). Depth is millimetres
(Redwood, ICL-NUIM as Open3D ships them). Frame i is the i-th colour/depth image in name order.
"""

from pathlib import Path

import numpy as np

from backend.capture.image_io import RGB_SUFFIXES
from backend.capture.readers.common import matrix, numbered_files, read_json, read_text
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "open3d_log"
DEPTH_SCALE = 1000.0
COLOR_DIRS = ("color", "image", "rgb")
DEPTH_SUFFIXES = (".png", ".npy", ".exr", ".tif", ".tiff")


def _log_file(path: Path) -> Path | None:
    if path.is_file() and path.suffix == ".log":
        return path
    logs = sorted(path.glob("*.log")) if path.is_dir() else []
    preferred = [p for p in logs if "traj" in p.name.lower()]
    return (preferred or logs or [None])[0]


def _root(path: Path) -> Path:
    return path.parent if path.is_file() else path


def detect(path: Path) -> bool:
    root = _root(path)
    return (_log_file(path) is not None and (root / "depth").is_dir()
            and any((root / d).is_dir() for d in COLOR_DIRS))


def read_log(path: Path) -> tuple[list[int], np.ndarray]:
    """Frame indices and (N, 4, 4) camera-to-world poses of a ``.log`` trajectory."""
    lines = [line.split() for line in read_text(path, "trajectory").splitlines() if line.strip()]
    if not lines or len(lines) % 5:
        raise Fire3DError(f"{path} has {len(lines)} non-empty lines; a .log trajectory has 5 per frame "
                          "(\"i j k\" then a 4x4 matrix): the file is truncated or corrupt.")
    indices, poses = [], []
    for k in range(0, len(lines), 5):
        try:
            header = [int(t) for t in lines[k]]
            rows = [[float(t) for t in row] for row in lines[k + 1:k + 5]]
            pose = np.asarray(rows, dtype=np.float64)
        except ValueError:
            pose, header = None, []
        if not header or pose is None or pose.shape != (4, 4):
            raise Fire3DError(f"{path} lines {k + 1}-{k + 5} are not \"i j k\" plus a 4x4 matrix: "
                              "the file is truncated or corrupt; re-export the trajectory.")
        indices.append(header[0])
        poses.append(pose)
    return indices, np.asarray(poses)


def read_intrinsic_json(path: Path) -> np.ndarray:
    """K (3x3) from an Open3D PinholeCameraIntrinsic JSON."""
    meta = read_json(path, "Open3D camera intrinsic")
    if "intrinsic_matrix" not in meta:
        raise Fire3DError(f"{path} has no \"intrinsic_matrix\" (Open3D PinholeCameraIntrinsic JSON expected).")
    return matrix(meta["intrinsic_matrix"], (9,), f"{path} intrinsic_matrix").reshape(3, 3).T  # column-major


def _intrinsic_json(root: Path) -> Path:
    for candidate in sorted(root.glob("*.json")):
        try:
            if "intrinsic_matrix" in candidate.read_text(errors="replace"):
                return candidate
        except OSError:
            continue
    raise Fire3DError(f"{root} has no Open3D intrinsic JSON (a file with \"intrinsic_matrix\"): add one, e.g. "
                      "written by open3d.io.write_pinhole_camera_intrinsic.")


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    root = _root(path)
    log_path = _log_file(path)
    indices, poses = read_log(log_path)
    K_path = _intrinsic_json(root)
    K = read_intrinsic_json(K_path)
    color_dir = next(root / d for d in COLOR_DIRS if (root / d).is_dir())
    colors = [p for p in numbered_files(color_dir, "*") if p.suffix.lower() in RGB_SUFFIXES]
    depths = [p for p in numbered_files(root / "depth", "*") if p.suffix.lower() in DEPTH_SUFFIXES]
    frames = []
    for i, pose in zip(indices, poses):
        if not (0 <= i < len(colors) and i < len(depths)):
            raise Fire3DError(f"{log_path} has a pose for frame {i} but {color_dir} holds {len(colors)} and "
                              f"{root / 'depth'} {len(depths)} images: the trajectory does not match the images.")
        frames.append(FrameSource(rgb_path=colors[i], depth_path=depths[i], K=K, T_world_cam=pose))
    return CaptureSource(root=root, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
