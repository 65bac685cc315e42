"""What every capture reader produces: posed RGB-D frames in metric, +Z-up world space.

Conventions (DESIGN.md): OpenCV pinhole cameras (x right, y down, z forward), ``K`` 3×3,
``T_world_cam`` 4×4 camera-to-world, depth as metric z-depth with 0 meaning invalid.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from backend.capture.rgb.config import EstimateConfig
from backend.settings import bounded


@dataclass
class Frame:
    """One posed RGB-D observation."""

    rgb: np.ndarray
    """(H, W, 3) uint8, sRGB."""
    depth: np.ndarray | None = None
    """(H, W) float32 metric z-depth in metres; 0 = invalid. None for RGB-only frames."""
    K: np.ndarray | None = None
    """(3, 3) float64 pinhole intrinsics; None when unknown."""
    T_world_cam: np.ndarray | None = None
    """(4, 4) float64 camera-to-world pose (OpenCV camera axes); None when unknown."""
    name: str = ""
    """Where the frame came from (its colour file), for messages."""
    timestamp: float | None = None
    """Seconds, when the source format has them."""
    confidence: np.ndarray | None = None
    """(H, W) uint8 LiDAR confidence level (0 low, 1 medium, 2 high) where the source records one; the
    capture check reports it (depth below ``min_confidence`` is already dropped)."""
    source: str | None = None
    """The input image's file name, or ``<video>#<frame index>``, for frames of RGB-only input (DESIGN.md)."""

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


@dataclass
class Capture:
    """A sequence of frames of one room, plus what is known about the world frame."""

    frames: list[Frame]
    up: np.ndarray | None = None
    """World up direction as a unit 3-vector; None when unknown (levelling estimates it)."""
    depth_scale: float = 1000.0
    """Stored depth value per metre, used when the capture is written as 16-bit PNG."""
    source: str = ""
    """Path the capture was read from."""
    source_format: str = "fire3d"
    """Name of the reader that produced it."""
    leveling_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    """Rotation applied to the source world to make +Z up (identity when already level)."""
    leveling_translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Translation applied after ``leveling_rotation`` (puts the floor at z = 0):
    ``p_level = leveling_rotation @ p_source + leveling_translation``."""
    gt_dir: Path | None = None
    """The capture's ``gt/`` folder when it is a benchmark capture with ground truth."""
    estimated: dict | None = None
    """How poses, depth and scale were estimated (DESIGN.md ``"estimated"``); None when all were given."""

    @property
    def has_depth(self) -> bool:
        return bool(self.frames) and all(f.depth is not None for f in self.frames)

    @property
    def has_poses(self) -> bool:
        return bool(self.frames) and all(
            f.T_world_cam is not None and f.K is not None for f in self.frames
        )

    @property
    def name(self) -> str:
        return Path(self.source).name if self.source else "capture"


ReaderName = Literal["fire3d", "nerfstudio", "tum", "scannet", "replica", "stray", "record3d", "polycam",
                     "scanner3d", "seven_scenes", "open3d_log", "images", "video"]
"""The capture readers, in detection order (``backend.capture.readers``)."""


@dataclass
class CaptureConfig:
    """How to read a capture: which frames, at what size, which depth to keep."""

    format: ReaderName | None = None
    """Force a reader by name instead of detecting the format."""
    max_frames: int = bounded(60, 0)
    """Keep at most this many frames, spread evenly over the sequence (after stride); 0 keeps all."""
    stride: int = bounded(1, 1)
    """Keep every n-th frame."""
    resize: tuple[int, int] | int | None = bounded(None, 16, 8192)
    """Resample frames to WIDTHxHEIGHT, or to WIDTH keeping the aspect; K is scaled too."""
    depth_min: float = bounded(0.0, 0.0)
    """Depth below this (metres) is marked invalid."""
    depth_max: float | None = bounded(None, 0.0)
    """Depth beyond this (metres) is marked invalid."""
    depth_scale: float | None = bounded(None, 1e-6)
    """Override the format's stored depth value per metre (1000 for millimetre PNGs)."""
    min_frames: int = bounded(1, 1)
    """Refuse captures with fewer frames than this after frame selection."""
    min_confidence: int = bounded(2, 0, 2)
    """Depth pixels whose LiDAR confidence (ARKit levels: 0 low, 1 medium, 2 high; Stray, Record3D, Polycam,
    3D Scanner App) is below this are dropped."""
    level: bool = True
    """Level a capture whose up direction is unknown (floor plane, else the mean camera up)."""
    check: Literal["off", "report", "ask"] = "report"
    """The capture check before the long stages of a job (blur, exposure, depth, parallax, floor seen):
    report writes capture_check.json/png into the scene folder and its findings into scene.json; ask
    does the same and, when it finds a problem, waits for the client to go on or cancel (the Blender
    panel's Go on / Cancel); off skips it."""
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    """RGB-only input (video, photos): how camera poses, metric depth and scale are estimated."""
