"""The RGB-only estimation steps in order (see the package docstring), with the checks between them."""

import logging
import time
from dataclasses import replace

import cv2
import numpy as np
import torch

from backend.capture.rgb import sfm, stereo
from backend.capture.rgb.config import EstimateConfig
from backend.capture.source import scale_intrinsics
from backend.capture.types import Capture, Frame
from backend.errors import Fire3DError

log = logging.getLogger("backend.capture")

MIN_FRAMES = 8
"""Fewer keyframes than this cannot give a trustworthy reconstruction."""
MIN_FEATURES = 60
"""Median SIFT features per keyframe below this: the frames show blank surfaces."""
MIN_BASELINE = 0.05
"""Camera centres must spread over at least this share of the median scene depth (else a tripod pan)."""
MAX_ROTATION_ONLY = 0.9
"""Refuse when at least this share of the matched pairs look like pure rotation (or one flat surface)."""
WORKING_DEPTH = 2.0
"""The reconstruction is first rescaled so its median sparse depth is this (a room's, in metres), so that
levelling's metric thresholds apply before the true scale is known."""

WALK_ADVICE = "walk sideways past the room while filming (a phone at chest height, slowly, 10-30 s)"


def _working_size(capture: Capture, max_width: int) -> Capture:
    frames = []
    for f in capture.frames:
        if f.width > max_width:
            size = (max_width, max(1, round(f.height * max_width / f.width)))
            f = replace(f, rgb=cv2.resize(f.rgb, size, interpolation=cv2.INTER_AREA))
        frames.append(f)
    return replace(capture, frames=frames)


def _check_input(capture: Capture, is_video: bool) -> None:
    n = len(capture.frames)
    if n == 1:
        raise Fire3DError(
            f"{capture.source}: a single photo has no depth, and estimating depth from one image needs a learned "
            "model this build does not have. Give a video or 10 or more photos taken while moving around the room, "
            "or an RGB-D capture.", code="bad_input")
    if n < MIN_FRAMES:
        what = "video gives" if is_video else "photo set has"
        raise Fire3DError(
            f"{capture.source}: the {what} only {n} usable keyframes (sharp and distinct), at least {MIN_FRAMES} are "
            f"needed: record a longer clip or more photos and {WALK_ADVICE}.", code="bad_input")
    # Counted as structure from motion extracts them (its thresholds and image size): the gate refuses what it
    # could not track, not what a stricter detector misses.
    sample = capture.frames[:: max(1, n // 6)]
    counts = [len(sfm.sift_features(f.rgb, 2000)[0]) for f in sample]
    if np.median(counts) < MIN_FEATURES:
        raise Fire3DError(
            f"{capture.source}: the frames show almost no texture (median {int(np.median(counts))} features per "
            f"frame, at least {MIN_FEATURES} needed), so camera motion cannot be tracked: blank walls, darkness or "
            "heavy blur. Film in good light, keep furniture and textured surfaces in view, and " + WALK_ADVICE + ".",
            code="bad_input")


def _check_baseline(capture: Capture, result: sfm.SfmResult) -> None:
    if result.rotation_only_pairs >= MAX_ROTATION_ONLY:
        raise Fire3DError(
            f"{capture.source}: the camera turned on the spot without moving ({result.rotation_only_pairs:.0%} of the "
            "frame pairs show rotation only, as from a tripod pan, or one flat surface), so depth cannot be "
            f"triangulated. Record again and {WALK_ADVICE}.", code="bad_input")
    centres = np.stack([result.T_world_cam[i][:3, 3] for i in result.registered])
    spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).max()) * 2
    depths = []
    for i in result.registered:
        ids = result.visible[i]
        if len(ids):
            cam = np.linalg.inv(result.T_world_cam[i])
            depths.append(np.median((result.points[ids] @ cam[:3, :3].T + cam[:3, 3])[:, 2]))
    scene_depth = float(np.median(depths)) if depths else 0.0
    if scene_depth <= 0 or spread < MIN_BASELINE * scene_depth:
        raise Fire3DError(
            f"{capture.source}: the camera turned on the spot without moving (tripod pan: camera path "
            f"{spread / max(scene_depth, 1e-9) * 100:.1f} % of the scene depth), so depth cannot be triangulated. "
            f"Record again and {WALK_ADVICE}.", code="bad_input")


def _depth_range(result: sfm.SfmResult, i: int) -> tuple[float, float]:
    cam = np.linalg.inv(result.T_world_cam[i])
    ids = result.visible[i]
    z = (result.points[ids] @ cam[:3, :3].T + cam[:3, 3])[:, 2] if len(ids) else np.zeros(0)
    z = z[z > 0]
    if len(z) < 5:
        return 0.3, 10.0
    return float(np.percentile(z, 2)) * 0.6, float(np.percentile(z, 98)) * 1.6


def _solve(capture: Capture, config: EstimateConfig, job, is_video: bool) -> tuple[sfm.SfmResult, list[str]]:
    """Structure from motion on the keyframes, with its refusals; (result, the frames it could not register)."""
    n = len(capture.frames)
    if job is not None:
        job.report("capture", 0.05, f"structure from motion on {n} keyframes")
    result = sfm.solve(capture.frames, [f.name for f in capture.frames], is_video, config, job)
    share = len(result.registered) / n
    if result.rotation_only_pairs >= MAX_ROTATION_ONLY:
        _check_baseline(capture, result)  # the clearer message when both apply
    dropped = [capture.frames[i].source or capture.frames[i].name for i in range(n) if i not in result.T_world_cam]
    if share < config.min_registered:
        raise Fire3DError(
            f"{capture.source}: structure from motion registered only {len(result.registered)} of {n} keyframes "
            f"({share:.0%}, at least {config.min_registered:.0%} needed): the frames overlap too little or show too "
            f"little texture. Record again with more overlap between views and {WALK_ADVICE}.", code="bad_input")
    if dropped:
        log.warning("%s: %d of %d keyframes could not be registered and were dropped: %s", capture.source,
                    len(dropped), n, ", ".join(dropped[:10]) + (" ..." if len(dropped) > 10 else ""))
    return result, dropped


def _from_track(capture: Capture, track, job) -> tuple[Capture, sfm.SfmResult]:
    """The keyframes undistorted with the solved camera's lens, and an :class:`sfm.SfmResult` of its poses with
    sparse points triangulated from them (for the stereo's neighbours and depth ranges)."""
    from backend.capture.rgb import track as camera_track

    if job is not None:
        job.report("capture", 0.05, f"solved camera from {track.path.name}: triangulating sparse points")
    frames, K, poses = [], {}, {}
    for i, f in enumerate(capture.frames):
        K[i] = camera_track.intrinsics_for(track, f.width, f.height)
        poses[i] = camera_track.pose_of(f, track)
        frames.append(replace(f, rgb=camera_track.undistort(f.rgb, K[i], track)))
    t = time.perf_counter()
    points, visible = camera_track.triangulate([f.rgb for f in frames], [K[i] for i in range(len(frames))],
                                               [poses[i] for i in range(len(frames))])
    n = len(frames)
    result = sfm.SfmResult(registered=list(range(n)), K=K, T_world_cam=poses, distortion=dict.fromkeys(range(n), 0.0),
                           points=points, visible=dict(enumerate(visible)),
                           timings={"triangulation": time.perf_counter() - t})
    if len(points) < 50:
        raise Fire3DError(
            f"{capture.source}: with the solved camera of {track.path}, only {len(points)} points could be "
            "triangulated between neighbouring keyframes: the frames show too little texture, or the track does not "
            "fit this clip (check its Start Frame and Frame Offset, and the solve error in the Movie Clip Editor).",
            code="bad_input")
    return replace(capture, frames=frames), result


def run(capture: Capture, config: EstimateConfig, job=None, track=None, level: bool = True) -> Capture:
    """See :func:`backend.capture.rgb.estimate_capture`."""
    timings: dict[str, float] = {}
    is_video = capture.source_format == "video"
    capture = _working_size(capture, config.max_width)
    _check_input(capture, is_video)
    n = len(capture.frames)

    t = time.perf_counter()
    if track is None:
        result, dropped = _solve(capture, config, job, is_video)
        timings["sfm"] = time.perf_counter() - t
    else:
        capture, result = _from_track(capture, track, job)
        dropped = []
        timings["track"] = time.perf_counter() - t
    _check_baseline(capture, result)
    metric_track = track is not None and track.scale_is_metric

    # Rescale to a room-like working scale (median sparse depth 2 m), so later metric thresholds apply;
    # a track solved in metres already is.
    depths = [_depth_range(result, i) for i in result.registered]
    median_depth = float(np.median([np.sqrt(lo / 0.6 * hi / 1.6) for lo, hi in depths]))
    working = 1.0 if metric_track else WORKING_DEPTH / max(median_depth, 1e-9)
    for i in result.registered:
        result.T_world_cam[i] = result.T_world_cam[i].copy()
        result.T_world_cam[i][:3, 3] *= working
    result.points = result.points * working

    t = time.perf_counter()
    if job is not None:
        job.report("capture", 0.45, f"multi-view stereo on {len(result.registered)} keyframes")
    frames = []
    for i in result.registered:
        f = capture.frames[i]
        rgb = sfm.undistort(f.rgb, result.K[i], result.distortion[i])
        frames.append(Frame(rgb=rgb, K=result.K[i], T_world_cam=result.T_world_cam[i], name=f.name,
                            timestamp=f.timestamp, source=f.source))
    device = stereo.pick_device(config.device)
    views = []
    for i, f in zip(result.registered, frames):
        h, w = f.rgb.shape[:2]
        sw, sh = max(16, round(w * config.stereo_scale)), max(16, round(h * config.stereo_scale))
        grey = cv2.resize(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), (sw, sh), interpolation=cv2.INTER_AREA)
        views.append(stereo.StereoView(
            grey=torch.from_numpy(grey.astype(np.float32)).to(device),
            K=torch.from_numpy(scale_intrinsics(f.K, sw / w, sh / h)).to(device),
            T_world_cam=torch.from_numpy(f.T_world_cam).to(device),
            depth_range=stereo.sweep_range(result.points, result.visible[i], f.K, f.T_world_cam, w, h)))
    centres = np.stack([f.T_world_cam[:3, 3] for f in frames])
    neighbours = stereo.choose_neighbours(centres, result.points, [result.visible[i] for i in result.registered],
                                          config.stereo_views)

    def progress(done: int, total: int) -> None:
        if job is not None:
            job.report("capture", 0.45 + 0.45 * done / total, f"depth of keyframe {done} of {total}")

    small = stereo.estimate_depth(views, neighbours, config, progress)
    frames = [replace(f, depth=cv2.resize(d, (f.width, f.height), interpolation=cv2.INTER_NEAREST))
              for f, d in zip(frames, small)]
    timings["stereo"] = time.perf_counter() - t
    # A keyframe whose neighbours confirmed none of its depth (too far from them, or blank) adds nothing.
    empty = [f for f in frames if not np.any(f.depth > 0)]
    if empty:
        log.warning("%s: no depth could be confirmed for %d keyframes, dropped: %s", capture.source, len(empty),
                    ", ".join(f.source or f.name for f in empty[:10]))
        dropped = dropped + [f.source or f.name for f in empty]
        frames = [f for f in frames if np.any(f.depth > 0)]
        if len(frames) < MIN_FRAMES:
            raise Fire3DError(
                f"{capture.source}: multi-view stereo confirmed depth in only {len(frames)} keyframes (at least "
                f"{MIN_FRAMES} needed): neighbouring views overlap too little or show too little texture. "
                f"Record again with more overlap and {WALK_ADVICE}.", code="bad_input")

    estimated_capture = replace(capture, frames=frames, up=None)
    if config.plane_fill:
        from backend.capture.rgb.planes import fill_planes

        t = time.perf_counter()
        estimated_capture = fill_planes(estimated_capture)
        timings["planes"] = time.perf_counter() - t

    t = time.perf_counter()
    from backend.capture.leveling import estimate_floor, level_capture
    from backend.capture.rgb.scale import metric_scale

    # One floor for both the scale and the levelling, found at the working scale (its metre thresholds hold there).
    floor = estimate_floor(estimated_capture)
    factor, scale_info = metric_scale(estimated_capture, config, from_tracking=metric_track, floor=floor)
    scaled = []
    for f in estimated_capture.frames:
        T = f.T_world_cam.copy()
        T[:3, 3] *= factor
        scaled.append(replace(f, T_world_cam=T, depth=(f.depth * factor).astype(np.float32)))
    timings["scale"] = time.perf_counter() - t
    estimated = {"poses": "sfm" if track is None else "blender_track", "depth": "mvs", "scale": scale_info,
                 "registered": len(result.registered), "keyframes": n, "dropped": dropped,
                 "rotation_only_pairs": result.rotation_only_pairs,
                 "timings_s": {**{f"{'sfm' if track is None else 'track'}_{k}": v for k, v in result.timings.items()},
                               **timings}}
    if track is not None:
        estimated["camera_track"] = str(track.path)
    estimated_capture = replace(estimated_capture, frames=scaled, estimated=estimated)
    return level_capture(estimated_capture, floor=floor.in_metres(factor)) if level else estimated_capture
