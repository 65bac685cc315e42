"""A camera solved elsewhere (Blender's Movie Clip Editor › Solve Camera Motion) used instead of SfM.

The track file is written by the add-on (DESIGN.md, backend protocol ``options.camera_track``)::

    {"width": 1920, "height": 1080, "K": [[...]], "distortion": {"model": "polynomial", "k1": 0, "k2": 0, "k3": 0},
     "scale_is_metric": true, "frames": [{"frame": 412, "T_world_cam": [[...OpenCV axes...]]}]}

``frame`` is the input frame index: the video frame index (the ``412`` of ``clip.mp4#412``), or for an image
folder the position of the image in the sorted sequence. ``K`` describes the clip at ``width`` × ``height``
(pixel centres at integer coordinates, OpenCV). Only the frames the track covers are used, keyframe selection
then picks among them as usual. Sparse points for the stereo's neighbour choice and depth ranges are
triangulated from SIFT matches with the known poses (two-view, checked by reprojection).
"""

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from backend.errors import Fire3DError

RADIAL_MODELS = ("polynomial", "brown", "none")
"""Distortion models this reader removes (radial k1, k2, k3; Brown with zero tangential terms)."""
MAX_REPROJECTION_PX = 2.0
"""A triangulated point must reproject within this many pixels in both views."""
MIN_ANGLE_DEG = 1.0
"""Points seen under a smaller triangulation angle carry no depth information."""


@dataclass
class CameraTrack:
    """A solved camera: shared intrinsics and a camera-to-world pose per input frame index."""

    path: Path
    width: int
    height: int
    K: np.ndarray
    distortion: np.ndarray
    """OpenCV coefficients (k1, k2, p1, p2, k3)."""
    scale_is_metric: bool
    poses: dict[int, np.ndarray]
    """Input frame index → camera-to-world (OpenCV axes)."""
    by_origin: dict[str, np.ndarray] | None = None
    """Frame ``source`` (``clip.mp4#412``, ``00.png``) → camera-to-world, once matched to the capture's frames."""


def _bad(path: Path, what: str) -> Fire3DError:
    return Fire3DError(f"camera track {path}: {what}. Solve the camera again in Blender's Movie Clip Editor (Solve "
                       "Camera Motion) and reconstruct again, or choose the clip as a file to let the backend "
                       "estimate the camera itself.", code="bad_input")


def _matrix(path: Path, value, shape: tuple[int, int], what: str) -> np.ndarray:
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _bad(path, f"{what} is not a matrix of numbers") from None
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise _bad(path, f"{what} must be a {shape[0]}x{shape[1]} matrix of finite numbers")
    return m


def read_track(path: str | Path) -> CameraTrack:
    """The track in ``path``; a clear :class:`Fire3DError` when the file is missing or malformed."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise Fire3DError(f"camera track {path} does not exist: give the camera_track.json Blender wrote, or "
                          "leave the option out to estimate the camera.", code="bad_input") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _bad(path, f"cannot be read as JSON ({exc})") from None
    if not isinstance(data, dict):
        raise _bad(path, "is not a JSON object")
    try:
        width, height = int(data["width"]), int(data["height"])
    except (KeyError, TypeError, ValueError):
        raise _bad(path, "needs the clip's \"width\" and \"height\" in pixels") from None
    if width < 16 or height < 16:
        raise _bad(path, f"a {width}x{height} clip is too small")
    K = _matrix(path, data.get("K"), (3, 3), "\"K\"")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-6:
        raise _bad(path, "\"K\" needs positive focal lengths and a last row 0 0 1")
    distortion = data.get("distortion") or {"model": "none"}
    model = str(distortion.get("model", "none")).lower() if isinstance(distortion, dict) else ""
    if model not in RADIAL_MODELS:
        coefficients = [v for k, v in distortion.items() if k != "model"] if isinstance(distortion, dict) else [1]
        if any(not isinstance(v, (int, float)) or abs(v) > 1e-9 for v in coefficients):
            raise Fire3DError(
                f"camera track {path}: lens distortion model {model!r} is not supported (polynomial and brown are). "
                "In the Movie Clip Editor set Track › Camera › Lens Distortion to Polynomial, solve again (refining "
                "K1, K2) and reconstruct again.", code="bad_input")
        model = "none"
    try:
        k = [float(distortion.get(key, 0.0) or 0.0) for key in ("k1", "k2", "k3", "p1", "p2")]
    except (TypeError, ValueError):
        raise _bad(path, "\"distortion\" coefficients must be numbers") from None
    if model == "none":
        k = [0.0] * 5
    if abs(k[3]) > 1e-9 or abs(k[4]) > 1e-9:
        raise Fire3DError(f"camera track {path}: tangential distortion (p1, p2) is not supported: solve with the "
                          "Polynomial lens model, or Brown with P1 and P2 left at 0.", code="bad_input")
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise _bad(path, "has no solved frames (\"frames\" is empty)")
    poses: dict[int, np.ndarray] = {}
    for n, entry in enumerate(frames):
        if not isinstance(entry, dict) or not isinstance(entry.get("frame"), int):
            raise _bad(path, f"frames[{n}] needs an integer \"frame\"")
        T = _matrix(path, entry.get("T_world_cam"), (4, 4), f"frames[{n}].T_world_cam")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0 or not np.allclose(
                T[3], [0, 0, 0, 1]):
            raise _bad(path, f"frames[{n}].T_world_cam is not a rigid camera-to-world transform (a rotation and a "
                             "translation; the object scale must be taken out)")
        poses[entry["frame"]] = T
    return CameraTrack(path=path, width=width, height=height, K=K,
                       distortion=np.array([k[0], k[1], 0.0, 0.0, k[2]]),
                       scale_is_metric=bool(data.get("scale_is_metric", False)), poses=poses)


def restrict_to_track(source, track: CameraTrack):
    """``source`` (a parsed :class:`backend.capture.source.CaptureSource`) with only the frames the track solved,
    and ``track.by_origin`` filled for them."""
    keep, by_origin = [], {}
    for position, fs in enumerate(source.frames):
        index = fs.rgb_index if fs.rgb_index is not None else position
        if index in track.poses:
            keep.append(fs)
            by_origin[fs.origin] = track.poses[index]
    if not keep:
        solved = sorted(track.poses)
        raise Fire3DError(
            f"camera track {track.path} solves frames {solved[0]}-{solved[-1]}, but {source.root} has frames "
            f"0-{len(source.frames) - 1} and none of them is solved: the track belongs to another clip or another "
            "frame range (check the Movie Clip's Start Frame and Frame Offset).", code="bad_input")
    track.by_origin = by_origin
    return replace(source, frames=keep)


def pose_of(frame, track: CameraTrack) -> np.ndarray:
    return track.by_origin[frame.source]


def intrinsics_for(track: CameraTrack, width: int, height: int) -> np.ndarray:
    """The track's K for a frame resampled to ``width`` × ``height``."""
    from backend.capture.source import scale_intrinsics

    if abs(width / height - track.width / track.height) > 0.01:
        raise Fire3DError(
            f"camera track {track.path} describes a {track.width}x{track.height} clip, but its frames are "
            f"{width}x{height} (another aspect ratio): the track belongs to another clip.", code="bad_input")
    return scale_intrinsics(track.K, width / track.width, height / track.height)


def undistort(rgb: np.ndarray, K: np.ndarray, track: CameraTrack) -> np.ndarray:
    """The pinhole image with the same ``K`` (the track's lens distortion removed)."""
    if not np.any(track.distortion):
        return rgb
    return cv2.undistort(rgb, K, track.distortion)


def triangulate(frames, K: list[np.ndarray], poses: list[np.ndarray], overlap: int = 4,
                max_features: int = 1500) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sparse points from SIFT matches between each frame and its next ``overlap`` frames, with known poses.

    Returns (N, 3) points and, per frame, the indices of the points it observes. Each point comes from one
    frame pair (two-view, Lowe's ratio test, reprojection within ``MAX_REPROJECTION_PX`` in both views, in
    front of both cameras, triangulation angle ≥ ``MIN_ANGLE_DEG``): enough for depth ranges and neighbours.
    """
    sift = cv2.SIFT_create(nfeatures=max_features)
    features = []
    for f in frames:
        kp, desc = sift.detectAndCompute(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), None)
        features.append((np.array([p.pt for p in kp], dtype=np.float64).reshape(-1, 2), desc))
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    points, visible = [], [[] for _ in frames]
    world_to_cam = [np.linalg.inv(T) for T in poses]
    min_cos = math.cos(math.radians(MIN_ANGLE_DEG))
    for i in range(len(frames)):
        for j in range(i + 1, min(len(frames), i + 1 + overlap)):
            (pi, di), (pj, dj) = features[i], features[j]
            if di is None or dj is None or len(di) < 8 or len(dj) < 8:
                continue
            pairs = [m[0] for m in matcher.knnMatch(di, dj, k=2)
                     if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
            if len(pairs) < 8:
                continue
            a = pi[[m.queryIdx for m in pairs]]
            b = pj[[m.trainIdx for m in pairs]]
            Pi, Pj = K[i] @ world_to_cam[i][:3], K[j] @ world_to_cam[j][:3]
            X = cv2.triangulatePoints(Pi, Pj, a.T, b.T)
            X = (X[:3] / np.where(np.abs(X[3]) < 1e-12, 1e-12, X[3])).T
            ok = np.ones(len(X), bool)
            for P, uv, T in ((Pi, a, world_to_cam[i]), (Pj, b, world_to_cam[j])):
                cam = X @ T[:3, :3].T + T[:3, 3]
                proj = X @ P[:, :3].T + P[:, 3]
                ok &= cam[:, 2] > 1e-6
                ok &= np.linalg.norm(proj[:, :2] / np.maximum(proj[:, 2:], 1e-12) - uv, axis=1) < MAX_REPROJECTION_PX
            ci, cj = poses[i][:3, 3], poses[j][:3, 3]
            ra, rb = X - ci, X - cj
            cos = (ra * rb).sum(1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1) + 1e-12)
            ok &= cos < min_cos
            start = sum(len(p) for p in points)
            good = X[ok]
            points.append(good)
            ids = np.arange(start, start + len(good))
            visible[i].append(ids)
            visible[j].append(ids)
    all_points = np.concatenate(points) if points else np.zeros((0, 3))
    return all_points, [np.concatenate(v) if v else np.zeros(0, np.int64) for v in visible]
