"""What a reader finds before any pixels are decoded, and the one loader that decodes them.

Readers only parse their format's text files into a :class:`CaptureSource` (paths, K,
poses). Frame selection happens on that list, so a 2,000-frame recording read with
``--max-frames 60`` decodes 60 images; decoding, resizing and depth clipping are then the
same for every format.
"""

import concurrent.futures
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from backend.capture import image_io
from backend.capture.image_io import ImagePath
from backend.capture.types import Capture, CaptureConfig, Frame
from backend.errors import Fire3DError
from backend.job import job_cores

log = logging.getLogger("backend.capture")


@dataclass
class FrameSource:
    """Where one frame's data lives."""

    rgb_path: ImagePath
    """Colour image, or the video holding the frame (then ``rgb_index`` is set)."""
    depth_path: ImagePath | None = None
    K: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    """Camera-to-world, OpenCV camera axes, in the source's world frame."""
    timestamp: float | None = None
    rgb_index: int | None = None
    """Frame number inside ``rgb_path`` when that is a video."""
    depth_scale: float | None = None
    """Per-frame override of the capture's stored depth value per metre."""
    depth_invalid_value: int | None = None
    """A stored depth value that means "no reading" (7-Scenes writes 65535)."""
    confidence_path: ImagePath | None = None
    """Per-pixel depth confidence (Stray/ARKit: 0 low, 1 medium, 2 high); low pixels are dropped."""
    confidence_step: int = 1
    """Stored confidence value per ARKit level (Polycam writes 0 / 127 / 255: 127)."""
    raw_shape: tuple[int, int] | None = None
    """(H, W) of raw depth / confidence buffers (Record3D ``.depth`` / ``.conf``), which carry no size."""
    resize_rgb_to_depth: bool = False
    """Colour is stored larger than depth (ScanNet, Stray): resample it to the depth image's size."""
    K_scales_with_rgb: bool = True
    """When colour is resampled to depth size: True if ``K`` describes the stored colour image (and is
    scaled with it), False if it already describes the depth-sized image."""

    source: str | None = None
    """Where an RGB-only frame came from (capture.json ``"source"``); derived from the file when None."""

    @property
    def origin(self) -> str:
        """The input image's file name, or ``<video>#<frame index>`` (DESIGN.md ``"source"``)."""
        if self.source is not None:
            return self.source
        if self.rgb_index is not None:
            return f"{self.rgb_path.name}#{self.rgb_index}"
        return self.rgb_path.name

    @property
    def name(self) -> str:
        if self.rgb_index is not None:
            return f"{self.rgb_path}#{self.rgb_index}"
        return str(self.rgb_path)


@dataclass
class CaptureSource:
    """A parsed capture: frame list plus world facts, nothing decoded yet."""

    root: Path
    format: str
    frames: list[FrameSource]
    depth_scale: float = 1000.0
    """Stored depth value per metre for integer depth images."""
    up: np.ndarray | None = None
    leveling_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    leveling_translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gt_dir: Path | None = None
    estimated: dict | None = None
    """capture.json's ``"estimated"`` block, passed through."""
    keyframes: bool = False
    """RGB-only image folder or video: pick sharp, distinct keyframes before decoding them."""


def select_frames(n: int, stride: int = 1, max_frames: int | None = None) -> list[int]:
    """Indices kept by ``--stride`` then ``--max-frames`` (spread evenly, first and last kept)."""
    if stride < 1:
        raise Fire3DError(f"--stride must be at least 1 (got {stride}).")
    idx = list(range(0, n, stride))
    if max_frames is not None:
        if max_frames < 1:
            raise Fire3DError(f"--max-frames must be at least 1 (got {max_frames}).")
        if len(idx) > max_frames:
            pick = np.round(np.linspace(0, len(idx) - 1, max_frames)).astype(int)
            idx = [idx[i] for i in pick]
    return idx


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K for an image resampled by (sx, sy), keeping pixel centres: u' + 0.5 = (u + 0.5) * s."""
    K = np.array(K, dtype=np.float64)
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def _resize(frame: Frame, size: tuple[int, int] | int) -> Frame:
    if isinstance(size, int):
        w, h = size, max(1, round(frame.height * size / frame.width))
    else:
        w, h = size
    if (frame.width, frame.height) == (w, h):
        return frame
    sx, sy = w / frame.width, h / frame.height
    rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR)
    # Nearest keeps depth edges sharp: no blended foreground/background "flying pixels".
    depth, confidence = (None if a is None else cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST)
                         for a in (frame.depth, frame.confidence))
    K = None if frame.K is None else scale_intrinsics(frame.K, sx, sy)
    return Frame(rgb=rgb, depth=depth, K=K, T_world_cam=frame.T_world_cam, name=frame.name,
                 timestamp=frame.timestamp, confidence=confidence, source=frame.source)


THUMB_WIDTH = 160


def _thumbnail(rgb: np.ndarray) -> np.ndarray:
    h = max(1, round(rgb.shape[0] * THUMB_WIDTH / rgb.shape[1]))
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, (THUMB_WIDTH, h), interpolation=cv2.INTER_AREA).astype(np.float32)


def select_keyframes(thumbnails: list[np.ndarray], max_frames: int | None = None,
                     blur_ratio: float = 0.5, min_change: float = 3.0) -> list[int]:
    """Keyframes of an RGB-only sequence from small grey thumbnails.

    A frame is *blurry* when its sharpness (variance of the Laplacian) is below ``blur_ratio`` × the
    sequence median; it is a *near-duplicate* when its mean absolute grey difference to the last kept
    frame is below ``min_change`` grey levels. Both are dropped (the first sharp frame is always kept),
    then at most ``max_frames`` are kept, spread evenly over the accumulated image motion
    (:func:`backend.capture.rgb.keyframes.spread_by_motion`; evenly over time when the view barely moves).
    """
    if not thumbnails:
        return []
    thumbnails = [np.asarray(t, dtype=np.float32) for t in thumbnails]
    sharpness = np.array([cv2.Laplacian(t, cv2.CV_32F).var() for t in thumbnails])
    sharp = sharpness >= blur_ratio * np.median(sharpness)
    keep: list[int] = []
    for i in np.flatnonzero(sharp):
        last = thumbnails[keep[-1]] if keep else None
        if last is None or last.shape != thumbnails[i].shape or np.abs(thumbnails[i] - last).mean() >= min_change:
            keep.append(int(i))
    if max_frames is not None and len(keep) > max_frames:
        from backend.capture.rgb.keyframes import spread_by_motion

        by_motion = spread_by_motion([thumbnails[i] for i in keep], max_frames)
        if by_motion is not None:
            return [keep[i] for i in by_motion]
    return [keep[i] for i in select_frames(len(keep), 1, max_frames)]


def _keyframe_sources(source: CaptureSource, options: CaptureConfig) -> list[FrameSource]:
    """Stride, then keyframe selection on thumbnails, then the ``--max-frames`` cap."""
    candidates = [source.frames[i] for i in select_frames(len(source.frames), options.stride)]
    thumbs = []
    videos = {fs.rgb_path for fs in candidates if fs.rgb_index is not None}
    by_video = {p: image_io.video_thumbnails(p, _thumbnail) for p in videos}
    # A video's header frame count can overstate what decodes; keep the frames that do.
    candidates = [fs for fs in candidates if fs.rgb_index is None or fs.rgb_index in by_video[fs.rgb_path]]
    for fs in candidates:
        thumbs.append(by_video[fs.rgb_path][fs.rgb_index] if fs.rgb_index is not None
                      else _thumbnail(image_io.read_rgb(fs.rgb_path)))
    return [candidates[i] for i in select_keyframes(thumbs, options.max_frames or None)]


def _load_depth(fs: FrameSource, rgb_shape: tuple[int, int], scale: float,
                options: CaptureConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """Metric depth with the configured range and confidence applied, and the confidence levels if any."""
    depth = image_io.read_depth(fs.depth_path, scale, invalid_value=fs.depth_invalid_value, raw_shape=fs.raw_shape)
    if depth.shape != rgb_shape and not fs.resize_rgb_to_depth:
        raise Fire3DError(
            f"{fs.depth_path} is {depth.shape[1]}x{depth.shape[0]} but its colour image "
            f"{fs.rgb_path} is {rgb_shape[1]}x{rgb_shape[0]}: depth and colour must be "
            "registered at the same size (re-export aligned depth)."
        )
    confidence = None
    if fs.confidence_path is not None:
        confidence = image_io.read_confidence(fs.confidence_path, raw_shape=fs.raw_shape) // fs.confidence_step
        if confidence.shape != depth.shape:
            confidence = cv2.resize(confidence, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_NEAREST)
        depth[confidence < options.min_confidence] = 0.0
    if options.depth_min > 0:
        depth[depth < options.depth_min] = 0.0
    if options.depth_max is not None:
        depth[depth > options.depth_max] = 0.0
    return depth, confidence


def check_inside(root: Path, path: Path) -> None:
    """Refuse a frame file that lies outside the capture (a path with ``..``, an absolute path, a symbolic link out)."""
    if isinstance(path, image_io.ArchiveMember):  # a member of a zip archive: the archive is the file on disk
        path = path.archive
    base = Path(root) if Path(root).is_dir() else Path(root).parent
    try:
        real, base = Path(path).resolve(), base.resolve()
    except (OSError, RuntimeError):  # a symbolic link loop
        raise Fire3DError(f"{path} cannot be resolved (a symbolic link loop?): replace it with the file.") from None
    if base not in real.parents and real != base:
        raise Fire3DError(f"{path} lies outside the capture {root} (it leads to {real}): a capture may only use "
                          "files inside its own folder; copy the file in instead of linking or pointing to it.")


def load(source: CaptureSource, options: CaptureConfig) -> Capture:
    """Decode the selected frames of ``source`` into a :class:`Capture`."""
    if not source.frames:
        raise Fire3DError(f"{source.root} holds no frames ({source.format} format): nothing to read.")
    for fs in source.frames:
        for path in (fs.rgb_path, fs.depth_path, fs.confidence_path):
            if path is not None:
                check_inside(source.root, path)
    if source.keyframes:
        chosen = _keyframe_sources(source, options)
    else:
        picked = select_frames(len(source.frames), options.stride, options.max_frames or None)
        chosen = [source.frames[i] for i in picked]

    videos: dict[Path, dict[int, np.ndarray]] = {}
    for fs in chosen:
        if fs.rgb_index is not None:
            videos.setdefault(fs.rgb_path, {})
    for path in videos:
        indices = [fs.rgb_index for fs in chosen if fs.rgb_path == path]
        videos[path] = image_io.read_video_frames(path, indices)

    depth_scale = options.depth_scale or source.depth_scale

    def decode(fs: FrameSource) -> tuple[Frame, bool]:
        rgb = videos[fs.rgb_path][fs.rgb_index] if fs.rgb_index is not None else image_io.read_rgb(fs.rgb_path)
        K = None if fs.K is None else np.asarray(fs.K, dtype=np.float64)
        depth = confidence = None
        if fs.depth_path is not None:
            scale = options.depth_scale or fs.depth_scale or depth_scale
            depth, confidence = _load_depth(fs, rgb.shape[:2], scale, options)
            if depth.shape != rgb.shape[:2]:  # only when fs.resize_rgb_to_depth (checked on loading)
                h, w = depth.shape
                sx, sy = w / rgb.shape[1], h / rgb.shape[0]
                if K is not None and fs.K_scales_with_rgb:
                    K = scale_intrinsics(K, sx, sy)
                rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR)
        frame = Frame(rgb=rgb, depth=depth, K=K,
                      T_world_cam=None if fs.T_world_cam is None else np.asarray(fs.T_world_cam, np.float64),
                      name=fs.name, timestamp=fs.timestamp, confidence=confidence,
                      source=fs.origin if (source.keyframes or fs.source is not None) else None)
        if options.resize is None:
            return frame, False
        size = (frame.width, frame.height)
        frame = _resize(frame, options.resize)
        return frame, (frame.width, frame.height) != size

    # Image decoding releases the GIL: frames decode on every core, in order (the first bad
    # frame's error is the one raised).
    with concurrent.futures.ThreadPoolExecutor(max_workers=job_cores()) as pool:
        decoded = list(pool.map(decode, chosen))
    frames = [frame for frame, _ in decoded]
    resized = sum(r for _, r in decoded)
    if resized:
        log.info("--resize: %d of %d frames resampled to %dx%d", resized, len(frames), frames[0].width,
                 frames[0].height)

    return Capture(frames=frames, up=source.up, depth_scale=depth_scale, source=str(source.root),
                   source_format=source.format, leveling_rotation=source.leveling_rotation,
                   leveling_translation=source.leveling_translation,
                   gt_dir=source.gt_dir, estimated=source.estimated)
