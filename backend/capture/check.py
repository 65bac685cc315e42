"""Capture check: is a recording good enough to reconstruct, told before the long stages run.

Per frame: sharpness (variance of the Laplacian of the grey image at a fixed width), exposure (mean
brightness, dark and clipped shares), depth coverage (share of pixels with valid depth), LiDAR confidence
(share of high-confidence pixels, where the app records it) and image features (ORB corners, which
structure from motion needs for RGB-only input). Over the capture: how far the camera moved against how
much it turned (parallax) and the share of the room's floor area that was seen. Every finding is a plain
sentence plus what to do about it. ``python -m backend capture INPUT --check [-o DIR]`` prints the
findings and writes ``capture_check.json`` and ``capture_check.png`` (a top-down map of what was seen,
cameras coloured by frame quality).
"""

import concurrent.futures
import json
import textwrap
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from backend.capture.types import Capture, Frame
from backend.job import job_cores

ANALYSIS_WIDTH = 320
"""Frames are measured at this width, so thresholds do not depend on the recording's resolution."""
SHARPNESS_MIN = 60.0
"""Variance of the Laplacian (grey levels², at ANALYSIS_WIDTH) below which a frame is blurred."""
SHARPNESS_RELATIVE = 0.25
"""A frame is also blurred below this fraction of the capture's median sharpness (a shaky moment)."""
DARK_MEAN = 45.0
"""Mean grey level (0–255) below which a frame is too dark."""
CLIPPED_SHARE = 0.25
"""Share of pixels at 250 or more above which a frame is overexposed."""
DEPTH_COVERAGE_MIN = 0.5
"""Share of pixels with valid depth below which a frame's depth is too sparse."""
HIGH_CONFIDENCE_MIN = 0.5
"""Share of high-confidence LiDAR pixels below which a frame's depth is unreliable."""
FEATURES_MIN = 150
"""ORB corners below which an RGB-only frame gives structure from motion too little to match."""
PARALLAX_MIN = 0.15
"""Camera travel (the spread of its positions) over the median depth below which views barely differ."""
TURN_MIN_DEG = 20.0
"""Only a camera that turned at least this much can be said to have turned on the spot."""
FLOOR_CELL_M = 0.1
"""Top-down map cell size."""
FLOOR_SEEN_MIN = 0.7
"""Share of the room's footprint that must have been seen."""
LOW_HEIGHT_M = 1.2
"""Points below this height (floor, furniture) count a map cell as seen; walls above it only outline the room."""
PROBLEM_SHARE = 0.3
"""A per-frame issue in more than this share of frames is a problem, not a warning."""


@dataclass
class FrameQuality:
    """What the check measured on one frame."""

    index: int
    name: str
    sharpness: float
    brightness: float
    clipped_share: float
    features: int
    depth_coverage: float | None = None
    high_confidence_share: float | None = None
    issues: list[str] = field(default_factory=list)
    """Codes of the findings this frame contributes to."""

    @property
    def grade(self) -> str:
        """``good``, ``fair`` (one issue) or ``poor`` (more, or blurred)."""
        if not self.issues:
            return "good"
        return "poor" if len(self.issues) > 1 or "blurred" in self.issues else "fair"


@dataclass
class Finding:
    """One thing wrong with the capture, for a person: what it is and what to do."""

    code: str
    severity: str
    """``problem`` (the result will suffer visibly) or ``warning``."""
    message: str
    advice: str
    frames: list[int] = field(default_factory=list)
    """Indices of the frames concerned (empty for capture-wide findings)."""

    def sentence(self) -> str:
        return f"{self.severity}: {self.message} {self.advice}"


@dataclass
class CaptureCheck:
    """The whole report."""

    source: str
    format: str
    frames: list[FrameQuality]
    findings: list[Finding]
    rgb_only: bool
    camera_travel_m: float | None = None
    """Spread of the camera positions: the diagonal of their bounding box."""
    camera_turn_deg: float | None = None
    """Largest angle between any two viewing directions."""
    median_depth_m: float | None = None
    parallax: float | None = None
    """``camera_travel_m / median_depth_m``."""
    floor_seen_share: float | None = None
    map: "TopDownMap | None" = None

    @property
    def ok(self) -> bool:
        return not any(f.severity == "problem" for f in self.findings)

    def to_json(self) -> dict:
        frames = [dict(asdict(f), grade=f.grade) for f in self.frames]
        return {"format": "fire3d-capture-check", "version": 1, "source": self.source, "reader": self.format,
                "ok": self.ok, "rgb_only": self.rgb_only,
                "summary": {"frames": len(self.frames), "camera_travel_m": self.camera_travel_m,
                            "camera_turn_deg": self.camera_turn_deg, "median_depth_m": self.median_depth_m,
                            "parallax": self.parallax, "floor_seen_share": self.floor_seen_share},
                "findings": [asdict(f) for f in self.findings], "frames": frames}


@dataclass
class TopDownMap:
    """A grid over the room's footprint (world xy, +Z up) saying which cells were seen."""

    origin: np.ndarray
    """(2,) world xy of cell (0, 0)'s corner."""
    footprint: np.ndarray
    """(H, W) bool: inside the convex outline of everything observed."""
    seen: np.ndarray
    """(H, W) bool: some floor or furniture point was observed in the cell."""


# ---------------------------------------------------------------------------------------------- per frame


def _grey(frame: Frame) -> np.ndarray:
    grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    h = max(1, round(frame.height * ANALYSIS_WIDTH / frame.width))
    interpolation = cv2.INTER_AREA if frame.width > ANALYSIS_WIDTH else cv2.INTER_LINEAR
    return cv2.resize(grey, (ANALYSIS_WIDTH, h), interpolation=interpolation)


def measure_frame(frame: Frame, index: int, orb) -> FrameQuality:
    grey = _grey(frame)
    quality = FrameQuality(
        index=index, name=frame.name,
        sharpness=float(cv2.Laplacian(grey.astype(np.float32), cv2.CV_32F).var()),
        brightness=float(grey.mean()), clipped_share=float((grey >= 250).mean()),
        features=len(orb.detect(grey, None)))
    if frame.depth is not None:
        quality.depth_coverage = float((frame.depth > 0).mean())
    if frame.confidence is not None:
        quality.high_confidence_share = float((frame.confidence >= 2).mean())
    return quality


def _frame_list(indices: list[int]) -> str:
    shown = ", ".join(str(i) for i in indices[:8])
    return shown + (f" and {len(indices) - 8} more" if len(indices) > 8 else "")


def _per_frame_findings(frames: list[FrameQuality], rgb_only: bool) -> list[Finding]:
    median_sharpness = float(np.median([f.sharpness for f in frames]))
    tests = [
        ("blurred", lambda f: f.sharpness < max(SHARPNESS_MIN, SHARPNESS_RELATIVE * median_sharpness),
         "{n} of {total} frames are blurred (frames {list}).",
         "Move the camera more slowly, add light, or pause for a moment at each view."),
        ("too_dark", lambda f: f.brightness < DARK_MEAN,
         "{n} of {total} frames are too dark (frames {list}).",
         "Turn the room lights on or film in daylight."),
        ("overexposed", lambda f: f.clipped_share > CLIPPED_SHARE,
         "{n} of {total} frames are overexposed (frames {list}).",
         "Avoid filming straight into windows or lamps; lock the exposure on the room."),
        ("sparse_depth", lambda f: f.depth_coverage is not None and f.depth_coverage < DEPTH_COVERAGE_MIN,
         "{n} of {total} frames have valid depth on less than half of the image (frames {list}).",
         "Stay between 0.3 and 5 m from surfaces; LiDAR misses glass, mirrors, black and distant surfaces."),
        ("low_confidence", lambda f: f.high_confidence_share is not None
         and f.high_confidence_share < HIGH_CONFIDENCE_MIN,
         "{n} of {total} frames have high LiDAR confidence on less than half of the image (frames {list}).",
         "Move closer and more slowly; low-confidence depth is dropped (see --min-confidence)."),
    ]
    if rgb_only:
        tests.append(("few_features", lambda f: f.features < FEATURES_MIN,
                      "{n} of {total} frames show too little texture to match between views (frames {list}).",
                      "Keep textured things in view: blank walls and floors give structure from motion "
                      "nothing to match."))
    findings = []
    for code, failing, message, advice in tests:
        bad = [f.index for f in frames if failing(f)]
        if not bad:
            continue
        for i in bad:
            frames[i].issues.append(code)
        severity = "problem" if len(bad) > PROBLEM_SHARE * len(frames) else "warning"
        findings.append(Finding(code, severity, message.format(n=len(bad), total=len(frames), list=_frame_list(bad)),
                                advice, bad))
    return findings


# ---------------------------------------------------------------------------------------- over the capture


def _motion(capture: Capture) -> tuple[float, float, float]:
    """(travel m, turn degrees, median depth m) of a posed capture."""
    centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    travel = float(np.linalg.norm(centres.max(0) - centres.min(0)))
    views = np.stack([f.T_world_cam[:3, 2] for f in capture.frames])
    cosines = np.clip(views @ views.T, -1.0, 1.0)
    turn = float(np.degrees(np.arccos(cosines.min())))
    depths = [f.depth[::4, ::4][f.depth[::4, ::4] > 0] for f in capture.frames if f.depth is not None]
    valid = np.concatenate(depths) if depths else np.zeros(0)
    return travel, turn, float(np.median(valid)) if valid.size else float("nan")


def _top_down(capture: Capture) -> TopDownMap | None:
    from backend.capture.observations import backproject

    clouds = [backproject(f, stride=4)[0] for f in capture.frames if f.depth is not None]
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    if len(points) < 10:
        return None
    floor = float(np.percentile(points[:, 2], 1))
    # The room is what was seen plus where the camera stood; the floor under the camera counts.
    centres = np.stack([f.T_world_cam[:2, 3] for f in capture.frames])
    extent = np.concatenate([points[:, :2], centres])
    origin = extent.min(0) - FLOOR_CELL_M
    size = np.ceil((extent.max(0) + FLOOR_CELL_M - origin) / FLOOR_CELL_M).astype(int) + 1
    cells = np.floor((points[:, :2] - origin) / FLOOR_CELL_M).astype(np.int32)
    camera_cells = np.floor((centres - origin) / FLOOR_CELL_M).astype(np.int32)
    # The hull of the occupied cells (the same polygon as the hull of every point, from far fewer).
    occupied = np.zeros((size[1], size[0]), np.uint8)
    occupied[cells[:, 1], cells[:, 0]] = 1
    occupied[camera_cells[:, 1], camera_cells[:, 0]] = 1
    footprint = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillConvexPoly(footprint, cv2.convexHull(cv2.findNonZero(occupied)), 1)
    seen = np.zeros_like(footprint, dtype=bool)
    low = points[:, 2] < floor + LOW_HEIGHT_M
    seen[cells[low, 1], cells[low, 0]] = True
    # Far surfaces are sampled sparsely: close single-cell gaps so only real holes stay unseen.
    seen = cv2.morphologyEx(seen.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
    return TopDownMap(origin=origin, footprint=footprint.astype(bool), seen=seen & footprint.astype(bool))


def _unseen_side(capture: Capture, topdown: TopDownMap) -> str:
    """Where the unseen part lies, in words, relative to the first camera's view."""
    unseen = topdown.footprint & ~topdown.seen
    rows, cols = np.nonzero(unseen)
    frows, fcols = np.nonzero(topdown.footprint)
    offset = (np.array([cols.mean(), rows.mean()]) - [fcols.mean(), frows.mean()]) * FLOOR_CELL_M
    T = capture.frames[0].T_world_cam
    right, forward = T[:2, 0], T[:2, 2]
    right = right / max(np.linalg.norm(right), 1e-9)
    forward = forward / max(np.linalg.norm(forward), 1e-9)
    x, y = float(offset @ right), float(offset @ forward)
    if max(abs(x), abs(y)) < 2 * FLOOR_CELL_M:
        return "patches all over the room"
    if abs(x) >= abs(y):
        return f"the {'right' if x > 0 else 'left'} side of the room (as seen from where filming started)"
    return f"the {'far' if y > 0 else 'near'} side of the room (as seen from where filming started)"


def check_capture(capture: Capture) -> CaptureCheck:
    """Measure every frame and the capture as a whole, and say what is wrong in plain words."""
    local = threading.local()  # an ORB detector is not thread-safe: one per thread

    def measure(i: int) -> FrameQuality:
        if not hasattr(local, "orb"):
            local.orb = cv2.ORB_create(nfeatures=1000)
        return measure_frame(capture.frames[i], i, local.orb)

    with concurrent.futures.ThreadPoolExecutor(max_workers=job_cores()) as pool:  # OpenCV releases the GIL
        frames = list(pool.map(measure, range(len(capture.frames))))
    rgb_only = not (capture.has_depth and capture.has_poses)
    check = CaptureCheck(source=capture.source, format=capture.source_format, frames=frames,
                         findings=_per_frame_findings(frames, rgb_only), rgb_only=rgb_only)
    if rgb_only:
        check.findings.append(Finding(
            "rgb_only", "warning",
            "This capture has no depth or no camera poses: they will be estimated from colour alone (structure "
            "from motion and multi-view stereo), with the metric scale taken from the camera height.",
            "Walk sideways past the room with textured surfaces in view; for exact scale give --known-distance, "
            "or record with a LiDAR app (Record3D, Polycam, 3D Scanner App or Stray Scanner)."))
    if not capture.has_poses or len(capture.frames) < 2:
        return check
    travel, turn, median_depth = _motion(capture)
    check.camera_travel_m, check.camera_turn_deg = round(travel, 3), round(turn, 1)
    if np.isfinite(median_depth):
        check.median_depth_m = round(median_depth, 3)
        check.parallax = round(travel / median_depth, 3)
        if check.parallax < PARALLAX_MIN and turn >= TURN_MIN_DEG:
            check.findings.append(Finding(
                "pure_rotation", "problem",
                f"The camera turned on the spot: it moved {100 * travel:.0f} cm while turning {turn:.0f} degrees, so "
                "each object was seen from one side only.",
                "Move sideways while filming: walk around the room and the objects instead of turning in place."))
        elif check.parallax < PARALLAX_MIN:
            check.findings.append(Finding(
                "little_motion", "warning",
                f"The camera barely moved ({100 * travel:.0f} cm): objects were seen from one side only.",
                "Walk around the room while filming so every object is seen from several sides."))
    if capture.has_depth and capture.up is not None and np.allclose(capture.up, [0, 0, 1]):
        topdown = _top_down(capture)
        if topdown is not None and topdown.footprint.any():
            check.map = topdown
            share = float(topdown.seen.sum() / topdown.footprint.sum())
            check.floor_seen_share = round(share, 3)
            if share < FLOOR_SEEN_MIN:
                check.findings.append(Finding(
                    "floor_unseen", "problem" if share < FLOOR_SEEN_MIN - 0.2 else "warning",
                    f"Only {100 * share:.0f}% of the room's floor area was seen: {_unseen_side(capture, topdown)} "
                    "was never seen.",
                    "Film that part of the room too, pointing the camera down at the floor and furniture."))
    return check


# ---------------------------------------------------------------------------------------------- the picture

GRADE_BGR = {"good": (80, 180, 60), "fair": (40, 160, 240), "poor": (50, 50, 220)}
MAP_PIXELS = 480
"""The map's longer side in pixels."""


def render_picture(capture: Capture, check: CaptureCheck) -> np.ndarray:
    """A BGR image: the top-down map (seen floor light, never-seen footprint red, cameras coloured by frame
    quality, the path joining them), a strip with one bar per frame, and a legend."""
    width = MAP_PIXELS
    parts = []
    if check.map is not None:
        m = check.map
        scale = MAP_PIXELS / max(m.footprint.shape)
        h, w = (np.array(m.footprint.shape) * scale).astype(int)
        grid = np.full(m.footprint.shape + (3,), 40, np.uint8)
        grid[m.footprint] = (70, 70, 170)  # footprint never seen: red
        grid[m.seen] = (210, 210, 210)
        img = cv2.resize(grid, (w, h), interpolation=cv2.INTER_NEAREST)[::-1].copy()  # +y up on screen
        pad = np.full((h + 20, max(width, w + 20), 3), 25, np.uint8)
        pad[10:10 + h, 10:10 + w] = img

        def to_px(xy):
            c = (np.asarray(xy[:2]) - m.origin) / FLOOR_CELL_M * scale
            return int(10 + c[0]), int(10 + h - c[1])

        centres = [to_px(f.T_world_cam[:3, 3]) for f in capture.frames]
        cv2.polylines(pad, [np.array(centres, np.int32).reshape(-1, 1, 2)], False, (150, 150, 150), 1, cv2.LINE_AA)
        for f, q, c in zip(capture.frames, check.frames, centres):
            tip = to_px(f.T_world_cam[:3, 3] + 0.25 * f.T_world_cam[:3, 2])
            cv2.line(pad, c, tip, GRADE_BGR[q.grade], 1, cv2.LINE_AA)
            cv2.circle(pad, c, 4, GRADE_BGR[q.grade], -1, cv2.LINE_AA)
        width = pad.shape[1]
        parts.append(pad)
    strip = np.full((40, width, 3), 25, np.uint8)
    n = max(1, len(check.frames))
    for q in check.frames:
        x0, x1 = int(10 + q.index * (width - 20) / n), int(10 + (q.index + 1) * (width - 20) / n)
        cv2.rectangle(strip, (x0, 8), (max(x0, x1 - 1), 32), GRADE_BGR[q.grade], -1)
    parts.append(strip)
    lines = [f"{Path(check.source).name}: {len(check.frames)} frames, "
             + ("looks good" if check.ok and not check.findings else
                f"{sum(f.severity == 'problem' for f in check.findings)} problem(s), "
                f"{sum(f.severity == 'warning' for f in check.findings)} warning(s)"),
             "frames: green good, orange one issue, red poor (blurred or several issues)"]
    if check.map is not None:
        lines.append(f"floor seen {100 * (check.floor_seen_share or 0):.0f}% (light); never seen: red; "
                     f"{FLOOR_CELL_M * 100:.0f} cm cells")
    for f in check.findings[:6]:
        lines += textwrap.wrap(f"- {f.message} {f.advice}", width=(width - 20) // 7, subsequent_indent="  ")
    legend = np.full((18 * len(lines) + 12, width, 3), 25, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(legend, text, (10, 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1,
                    cv2.LINE_AA)
    parts.append(legend)
    return np.concatenate(parts, axis=0)


def write_check(capture: Capture, check: CaptureCheck, folder: Path) -> None:
    """``capture_check.json`` and ``capture_check.png`` in ``folder``."""
    from backend.errors import Fire3DError

    folder = Path(folder)
    (folder / "capture_check.json").write_text(json.dumps(check.to_json(), indent=1) + "\n")
    if not cv2.imwrite(str(folder / "capture_check.png"), render_picture(capture, check)):
        raise Fire3DError(f"could not write {folder / 'capture_check.png'}: check the folder is writable and has "
                          "space.")
