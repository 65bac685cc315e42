"""TUM RGB-D: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (timestamp lists), depth / 5000.

Colour and depth are associated by timestamp (nearest, at most 0.02 s apart, each used once, like
TUM's ``associate.py``); each pair then takes the ground-truth pose nearest the colour timestamp,
also within 0.02 s. Ground truth is ``timestamp tx ty tz qx qy qz qw`` camera-to-world (OpenCV
camera axes). Intrinsics: a ``calibration.txt`` (or ``camera.txt``) with ``fx fy cx cy`` in the
folder wins; otherwise TUM's published values for the sensor named in the folder
(``freiburg1|2|3``), and freiburg1 (517.3, 516.5, 318.6, 255.3) when the name says nothing.
TUM images are not undistorted; the distortion is small and ignored.
"""

from pathlib import Path

import numpy as np

from backend.capture.readers.common import intrinsics, log, pose_from_quaternion, read_text, table
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "tum"
DEPTH_SCALE = 5000.0
MAX_DIFFERENCE_S = 0.02
SENSORS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
CALIBRATION_FILES = ("calibration.txt", "camera.txt")


def detect(path: Path) -> bool:
    return path.is_dir() and all((path / n).is_file() for n in ("rgb.txt", "depth.txt", "groundtruth.txt"))


def _file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    stamps, names = [], []
    for lineno, line in enumerate(read_text(path, "TUM file list").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            stamp = float(parts[0])
        except ValueError:
            stamp = float("nan")
        if len(parts) < 2 or not np.isfinite(stamp):
            raise Fire3DError(f"{path} line {lineno} is not \"timestamp filename\": {line[:60]!r}. "
                              "Fix or re-export it.")
        stamps.append(stamp)
        names.append(parts[1])
    if not stamps:
        raise Fire3DError(f"{path} lists no frames.")
    return np.asarray(stamps), names


def associate(a: np.ndarray, b: np.ndarray, max_difference: float = MAX_DIFFERENCE_S) -> list[tuple[int, int]]:
    """Pairs (i, j) with |a[i] - b[j]| < max_difference, closest first, each index used once."""
    order = np.argsort(b)
    b_sorted = b[order]
    lo = np.searchsorted(b_sorted, a - max_difference, side="left")
    hi = np.searchsorted(b_sorted, a + max_difference, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(len(a)), counts)
    jb = np.concatenate([np.arange(s, e) for s, e in zip(lo, hi)]) if len(a) else np.zeros(0, int)
    diff = np.abs(a[ia] - b_sorted[jb])
    pairs, used_a, used_b = [], set(), set()
    for k in np.argsort(diff, kind="stable"):
        i, j = int(ia[k]), int(order[jb[k]])
        if diff[k] < max_difference and i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _intrinsics(root: Path) -> np.ndarray:
    for name in CALIBRATION_FILES:
        if (root / name).is_file():
            values = table(root / name, "camera calibration (fx fy cx cy)").ravel()
            if len(values) < 4:
                raise Fire3DError(f"{root / name} must start with fx fy cx cy.")
            return intrinsics(*values[:4])
    sensor = next((s for s in SENSORS if s in root.name.lower()), "freiburg1")
    return intrinsics(*SENSORS[sensor])


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    rgb_t, rgb_names = _file_list(path / "rgb.txt")
    depth_t, depth_names = _file_list(path / "depth.txt")
    gt = table(path / "groundtruth.txt", "TUM ground-truth trajectory", columns=8)
    pairs = associate(rgb_t, depth_t)
    gt_t = gt[:, 0]
    order = np.argsort(gt_t)
    nearest = np.clip(np.searchsorted(gt_t[order], rgb_t), 1, max(len(gt_t) - 1, 1))
    candidates = np.stack([order[nearest - 1], order[np.minimum(nearest, len(gt_t) - 1)]], axis=1)
    best = candidates[np.arange(len(rgb_t)), np.argmin(np.abs(gt_t[candidates] - rgb_t[:, None]), axis=1)]
    poses = pose_from_quaternion(gt[best, 1:4], gt[best, 4:8])
    K = _intrinsics(path)
    frames = []
    for i, j in pairs:
        if abs(gt_t[best[i]] - rgb_t[i]) >= MAX_DIFFERENCE_S:
            continue
        frames.append(FrameSource(rgb_path=path / rgb_names[i], depth_path=path / depth_names[j], K=K,
                                  T_world_cam=poses[i], timestamp=float(rgb_t[i])))
    dropped = len(rgb_t) - len(frames)
    if dropped:
        log.warning("%s: %d of %d colour frames have no depth or ground-truth pose within %.2f s; skipped",
                    path, dropped, len(rgb_t), MAX_DIFFERENCE_S)
    if not frames:
        raise Fire3DError(f"{path}: no colour frame has both a depth frame and a ground-truth pose within "
                          f"{MAX_DIFFERENCE_S} s: check that rgb.txt, depth.txt and groundtruth.txt are from "
                          "one recording.")
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
