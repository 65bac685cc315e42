"""Reading and writing the images of a capture, with errors that name the file."""

import os
from pathlib import Path

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is imported: float depth in .exr

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from backend.errors import Fire3DError  # noqa: E402

RGB_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An 8-bit sRGB image as (H, W, 3) uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: every frame listed in the capture needs its colour image.")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise Fire3DError(f"{path} cannot be read as an image (truncated or corrupt?): re-export that frame.")
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise Fire3DError(f"{path} is a {img.dtype} image; colour frames must be 8-bit.")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def read_depth(path: str | os.PathLike, depth_scale: float, invalid_value: int | None = None) -> np.ndarray:
    """Metric z-depth as (H, W) float32; 0 where invalid.

    Integer images are divided by ``depth_scale`` (stored value per metre); float images
    (.npy, .exr, float TIFF) are taken as metres already. ``invalid_value`` is a stored value
    that means "no reading" (e.g. 65535 in 7-Scenes).
    """
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: every frame listed in the capture needs its depth image.")
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for a damaged file
            raise Fire3DError(f"{path} cannot be read as a depth array ({exc}): re-export that frame.") from None
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.size == 0:
            raise Fire3DError(f"{path} cannot be read as a depth image (truncated or corrupt?): re-export it.")
    if raw.ndim == 3:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise Fire3DError(f"{path} is not a single-channel depth image (shape {raw.shape}).")
    if np.issubdtype(raw.dtype, np.integer):
        depth = raw.astype(np.float32) / np.float32(depth_scale)
        if invalid_value is not None:
            depth[raw == invalid_value] = 0.0
    elif np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float32)
    else:
        raise Fire3DError(f"{path} has unsupported depth type {raw.dtype}.")
    depth[~np.isfinite(depth)] = 0.0
    depth[depth < 0] = 0.0
    return depth


def read_confidence(path: str | os.PathLike) -> np.ndarray:
    """A per-pixel depth confidence map (Stray/ARKit: 0 low, 1 medium, 2 high) as (H, W) uint8."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: the depth confidence map of this frame is expected there.")
    conf = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if conf is None or conf.size == 0:
        raise Fire3DError(f"{path} cannot be read as a confidence image (truncated or corrupt?): re-export it.")
    if conf.ndim == 3:
        conf = conf[..., 0]
    return conf.astype(np.uint8)


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    path = Path(path)
    ok = cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise Fire3DError(f"could not write {path}: check the folder is writable and has space.")


def write_depth_png(path: str | os.PathLike, depth: np.ndarray, depth_scale: float) -> None:
    """16-bit PNG, value = round(metres × depth_scale); depth beyond the range is dropped (0)."""
    path = Path(path)
    scaled = np.round(depth.astype(np.float64) * depth_scale)
    scaled[(scaled < 0) | (scaled > 65535) | ~np.isfinite(scaled)] = 0
    if not cv2.imwrite(str(path), scaled.astype(np.uint16)):
        raise Fire3DError(f"could not write {path}: check the folder is writable and has space.")


def read_video_frames(path: str | os.PathLike, indices: list[int] | None = None) -> dict[int, np.ndarray]:
    """Decode the given frame indices (all when None) of a video as uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing.")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
    wanted = None if indices is None else set(indices)
    last = None if indices is None else max(indices, default=-1)
    out: dict[int, np.ndarray] = {}
    i = 0
    try:
        while last is None or i <= last:
            ok, img = cap.read()
            if not ok:
                break
            if wanted is None or i in wanted:
                out[i] = np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            i += 1
    finally:
        cap.release()
    if not out:
        raise Fire3DError(f"{path} has no decodable frames (truncated?): re-export the video.")
    if wanted is not None and len(out) < len(wanted):
        missing = sorted(wanted - set(out))
        raise Fire3DError(
            f"{path} ends after {i} frames but frame {missing[0]} was expected: "
            "the video is truncated or does not match its depth/pose files."
        )
    return out


def video_frame_count(path: str | os.PathLike) -> int:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return n


def video_thumbnails(path: str | os.PathLike, make_thumbnail) -> dict[int, np.ndarray]:
    """``make_thumbnail(rgb)`` of every frame of a video, decoding one frame at a time."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing.")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
    out: dict[int, np.ndarray] = {}
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            out[len(out)] = make_thumbnail(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not out:
        raise Fire3DError(f"{path} has no decodable frames (truncated?): re-export the video.")
    return out
