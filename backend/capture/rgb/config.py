"""Settings of pose, depth and scale estimation for RGB-only captures (``capture.estimate``)."""

from dataclasses import dataclass
from typing import Literal

from backend.settings import bounded


@dataclass
class EstimateConfig:
    """How an RGB-only capture (video, photos) gets camera poses, intrinsics, metric depth and scale."""

    enabled: bool = True
    """Estimate poses and depth of RGB-only input; off reads its frames as they are (without depth or poses),
    which only ``capture`` can write and no later stage can use."""
    max_width: int = bounded(640, 64, 8192)
    """Frames wider than this are resampled to this width before estimation (and the capture keeps that size):
    photos of 12 megapixels need minutes, not seconds, and the later stages use 320-640 pixels anyway."""
    matching: Literal["auto", "sequential", "exhaustive"] = "auto"
    """Which frame pairs structure from motion matches: auto is sequential (with loop candidates) for a
    video or a long photo set, exhaustive for up to ``exhaustive_max_frames`` photos."""
    exhaustive_max_frames: int = bounded(40, 2)
    """With matching auto: photo sets up to this size match every pair."""
    sequential_overlap: int = bounded(8, 1)
    """Sequential matching: each frame is matched with this many following frames."""
    loop_candidates: int = bounded(1, 0)
    """Sequential matching: each frame is also matched with this many most similar far-away frames (one closes
    the dev rooms' loops as well as three, at a quarter of the CPU time: mostly wrong pairs otherwise)."""
    max_features: int = bounded(2048, 256, 32768)
    """SIFT features per frame."""
    min_registered: float = bounded(0.6, 0.0, 1.0)
    """Refuse the capture when structure from motion registers a smaller share of the keyframes."""
    camera_height: float = bounded(1.45, 0.1, 10.0)
    """Metric scale: the cameras' median height above the floor, in metres (a hand-held phone)."""
    scale: float = bounded(1.0, 1e-3, 1e3)
    """Multiply the estimated metric scale by this (0.9 when a previous result came out 10 % too large)."""
    known_distance: str | None = None
    """Metric scale from a known length instead of the camera height: "X1,Y1,Z1,X2,Y2,Z2,METRES", two points
    as they appear in the scene estimated with the default scale, and their true distance in metres."""
    camera_track: str | None = None
    """A camera solved elsewhere (camera_track.json, as Blender's add-on writes it for a Movie Clip with a solved
    camera): its poses and intrinsics replace structure from motion, and its scale is kept when it is metric."""
    stereo_views: int = bounded(6, 1, 12)
    """Source frames compared with each keyframe in multi-view stereo (its best neighbours); per pixel the two that
    match best count, so more views give near objects, which leave a view quickly, more chances to be seen twice."""
    stereo_depths: int = bounded(48, 8, 512)
    """Depth planes swept per keyframe (uniform in inverse depth over the sparse points' range; a parabola through
    the cheapest plane's neighbours gives sub-plane depth, so 48 match 64 on the dev rooms at three quarters of the
    cost)."""
    stereo_scale: float = bounded(0.5, 0.1, 1.0)
    """Multi-view stereo runs at this fraction of the frame size; depth is upsampled to full size."""
    stereo_window: int = bounded(5, 3, 15)
    """Side, in pixels, of the ZNCC matching window (odd)."""
    min_texture: float = bounded(2.0, 0.0, 255.0)
    """Pixels whose matching window varies less than this (grey levels, standard deviation) get no
    photometric depth (blank walls)."""
    min_consistent_views: int = bounded(2, 0, 12)
    """A depth is kept when at least this many neighbouring depth maps agree with it."""
    strong_match_cost: float = bounded(0.3, 0.0, 2.0)
    """...or when one neighbour agrees and its matching cost (1 − ZNCC) is below this (0: never): a sure match
    on a surface few views see."""
    smooth_radius: int = bounded(3, 0, 8)
    """Each kept depth is averaged (in inverse depth) with its neighbours of about the same depth within this many
    pixels (stereo size) either side (0: not at all): matching noise on a far wall, ±10 cm, made slabs in front of
    it. Radius 3 gave dev AP25 (estimated depth) 0.655, radius 2 0.644, none 0.629."""
    plane_fill: bool = False
    """Fill textureless areas of large planes (walls, floor) from the plane fitted to their estimated depth."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where multi-view stereo runs (torch): auto uses a CUDA GPU when there is one."""
