"""A Movie Clip's solved camera (Movie Clip Editor › Solve Camera Motion), written for the backend.

The backend then uses these poses and intrinsics instead of its own structure from motion
(DESIGN.md, ``options.camera_track``). Conversions:

- Pose: Blender's Camera Solver constraint puts the camera at ``M @ reconstructed.matrix``, where
  ``M`` is the camera object's transform without the constraint (parent included). Set Origin,
  Set Floor and Set Scale edit ``M`` (Set Scale multiplies its scale), so the result is in the
  user's oriented, scaled world. The scale is taken out of the rotation, and Blender camera axes
  (−Z forward, +Y up) become OpenCV's: ``R_cv = R_bl @ diag(1, -1, -1)``.
- Intrinsics: the tracking camera's focal length in pixels; its principal point is given in
  Blender's frame coordinates (origin at the bottom-left corner, +Y up), OpenCV's pixel
  centres sit at integer coordinates from the top-left: ``cx = px - 0.5``, ``cy = H - py - 0.5``.
- Frames: a reconstructed camera's ``frame`` is a clip frame (1 = the clip's first frame as
  played); the input frame index the backend reads is ``frame - 1 + clip.frame_offset``.
- Scale: metric when the user set one (the solver camera's scale is not 1, as Set Scale leaves it).
"""

import json
from pathlib import Path

import numpy as np

BLENDER_TO_OPENCV_CAMERA = np.diag([1.0, -1.0, -1.0])


class TrackError(ValueError):
    """The clip's solve cannot be used as it is; the message says what to change."""


def has_solved_camera(clip) -> bool:
    return clip is not None and clip.tracking.reconstruction.is_valid and len(clip.tracking.reconstruction.cameras) > 0


def solver_camera(scene, clip):
    """The scene's camera object that a Camera Solver constraint ties to ``clip``, or None."""
    for obj in scene.objects:
        if obj.type != "CAMERA":
            continue
        for constraint in obj.constraints:
            if constraint.type != "CAMERA_SOLVER" or constraint.mute:
                continue
            if constraint.clip == clip or (constraint.use_active_clip and scene.active_clip == clip):
                return obj
    return None


def _orientation(obj) -> np.ndarray:
    """The object's world matrix as it is before its constraints: parent, parent inverse, own transform."""
    if obj is None:
        return np.eye(4)
    M = np.array(obj.matrix_basis, dtype=np.float64)
    if obj.parent is not None:
        M = np.array(obj.parent.matrix_world, dtype=np.float64) @ np.array(obj.matrix_parent_inverse) @ M
    return M


def opencv_pose(M: np.ndarray) -> tuple[np.ndarray, float]:
    """(OpenCV camera-to-world, uniform scale taken out) of a Blender camera's world matrix ``M``."""
    M = np.array(M, dtype=np.float64)
    R = M[:3, :3]
    det = np.linalg.det(R)
    if det <= 0:
        raise TrackError("the solved camera is mirrored (a negative scale on the camera or its parent): "
                         "clear it and reconstruct again")
    scale = float(np.cbrt(det))
    R = R / scale
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
        raise TrackError("the solved camera (or its parent) is scaled unevenly: give it the same scale on all "
                         "three axes (Set Scale does) and reconstruct again")
    T = np.eye(4)
    T[:3, :3] = R @ BLENDER_TO_OPENCV_CAMERA
    T[:3, 3] = M[:3, 3]
    return T, scale


def intrinsics(clip) -> tuple[np.ndarray, dict]:
    """(OpenCV K at the clip's full size, DESIGN.md ``distortion`` block) of the clip's tracking camera."""
    camera = clip.tracking.camera
    width, height = clip.size
    if abs(camera.pixel_aspect - 1.0) > 1e-6:
        raise TrackError(f"the clip's tracking camera has pixel aspect {camera.pixel_aspect:g}: anamorphic clips "
                         "are not supported yet; reconstruct the clip as a file to let the backend solve it")
    f = float(camera.focal_length_pixels)
    nx, ny = camera.principal_point  # -1..1 over the frame, from its centre, +Y up
    px, py = (1.0 + nx) * width / 2.0, (1.0 + ny) * height / 2.0
    K = np.array([[f, 0.0, px - 0.5], [0.0, f, height - py - 0.5], [0.0, 0.0, 1.0]])
    model = camera.distortion_model
    if model == "POLYNOMIAL":
        distortion = {"model": "polynomial", "k1": camera.k1, "k2": camera.k2, "k3": camera.k3}
    elif model == "BROWN":
        if abs(camera.brown_k4) > 1e-9:
            raise TrackError("the clip's Brown lens model uses K4, which the backend cannot remove: set K4 to 0 "
                             "(or use Polynomial), solve again and reconstruct again")
        distortion = {"model": "brown", "k1": camera.brown_k1, "k2": camera.brown_k2, "k3": camera.brown_k3,
                      "p1": camera.brown_p1, "p2": camera.brown_p2}
    elif model == "DIVISION":
        distortion = {"model": "division", "k1": camera.division_k1, "k2": camera.division_k2}
    else:
        distortion = {"model": model.lower(), "k1": camera.nuke_k1, "k2": camera.nuke_k2}
    return K, {k: (float(v) if k != "model" else v) for k, v in distortion.items()}


def camera_track(clip, scene) -> dict:
    """The DESIGN.md camera track of ``clip``'s solved camera, in ``scene``'s world."""
    if not has_solved_camera(clip):
        raise TrackError(f"the Movie Clip {clip.name!r} has no solved camera: Solve Camera Motion first")
    M = _orientation(solver_camera(scene, clip))
    K, distortion = intrinsics(clip)
    frames, scales = [], []
    for camera in clip.tracking.reconstruction.cameras:
        T, scale = opencv_pose(M @ np.array(camera.matrix, dtype=np.float64))
        scales.append(scale)
        frames.append({"frame": int(camera.frame) - 1 + int(clip.frame_offset), "T_world_cam": T.tolist()})
    scale = float(np.median(scales))
    return {"width": int(clip.size[0]), "height": int(clip.size[1]), "K": K.tolist(), "distortion": distortion,
            "scale_is_metric": abs(scale - 1.0) > 1e-6, "tracking_scale": scale,
            "average_error_px": float(clip.tracking.reconstruction.average_error),
            "clip": clip.name, "frames": frames}


def write_camera_track(clip, scene, path: Path) -> Path:
    """Write ``clip``'s camera track to ``path`` (whole or not at all)."""
    track = camera_track(clip, scene)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(track), encoding="utf-8")
    partial.replace(path)
    return path
