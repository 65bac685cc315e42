"""The capture's camera, rebuilt in Blender: an animated camera over the clip's frames.

scene.json's ``cameras`` gives every frame's OpenCV camera-to-world pose and the pinhole
intrinsics. The camera gets a keyframe per capture frame on the Blender frame that frame came
from (``clip.mp4#412`` → the clip's frame 412), the lens and shift of the intrinsics, and, when the
clip is a Movie Clip, the clip as its background, so simulated objects can be rendered over the
original plate at once.
"""

import re
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from .scene_format import CameraPath

SENSOR_WIDTH_MM = 36.0
OPENCV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])
"""``R_bl = R_cv @ diag(1, -1, -1)`` (DESIGN.md): Blender cameras look down −Z with +Y up."""


def blender_frames(path: CameraPath, frame_start: int = 1, frame_offset: int = 0,
                   first_number: int | None = None) -> list[int]:
    """The Blender frame of each capture frame: its video frame index when known, else its order.

    A Movie Clip shows video frame ``scene_frame - frame_start + frame_offset`` (Blender's clip remapping);
    for an image-sequence clip whose first image is numbered ``first_number``, a frame's index is its
    file's number minus that."""
    frames = []
    for i, source in enumerate(path.sources):
        match = re.search(r"#(\d+)$", source)
        number = re.search(r"(\d+)\D*$", source) if first_number is not None else None
        if match:
            index = int(match.group(1))
        elif number:
            index = int(number.group(1)) - first_number
        else:
            index = i
        frames.append(frame_start - frame_offset + index)
    return frames


def sequence_start(clip: bpy.types.MovieClip | None) -> int | None:
    """The number in the first image's name of an image-sequence clip, else None."""
    if clip is None or clip.source != "SEQUENCE":
        return None
    match = re.search(r"(\d+)\D*$", Path(clip.filepath).name)
    return int(match.group(1)) if match else None


def camera_matrix(T_world_cam: np.ndarray) -> Matrix:
    """A Blender camera's matrix_world from an OpenCV camera-to-world pose."""
    T = np.array(T_world_cam, dtype=np.float64)
    T[:3, :3] = T[:3, :3] @ OPENCV_TO_BLENDER_CAMERA
    return Matrix(T.tolist())


def build_camera(path: CameraPath, name: str, collection: bpy.types.Collection, created: list,
                 clip: bpy.types.MovieClip | None = None) -> bpy.types.Object:
    """The animated camera, linked into ``collection``; every datablock made is appended to ``created``."""
    data = bpy.data.cameras.new(name)
    created.append(data)
    fx, fy, cx, cy = path.K[0, 0], path.K[1, 1], path.K[0, 2], path.K[1, 2]
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = SENSOR_WIDTH_MM
    data.lens = fx / path.width * SENSOR_WIDTH_MM
    # Blender's shift is in units of the larger image side; OpenCV's principal point in pixels.
    side = max(path.width, path.height)
    data.shift_x = (path.width / 2 - cx) / side
    data.shift_y = (cy - path.height / 2) / side
    data.clip_start, data.clip_end = 0.05, 200.0
    obj = bpy.data.objects.new(name, data)
    created.append(obj)
    collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    obj["fire3d_aspect_y"] = float(fy / fx)  # non-square pixels: Blender keeps them in the render settings
    frame_start, frame_offset = (clip.frame_start, clip.frame_offset) if clip is not None else (1, 0)
    for frame, T in zip(blender_frames(path, frame_start, frame_offset, sequence_start(clip)), path.T_world_cam):
        obj.matrix_world = camera_matrix(T)
        obj.keyframe_insert("location", frame=frame)
        obj.keyframe_insert("rotation_quaternion", frame=frame)
    if obj.animation_data is not None and obj.animation_data.action is not None:
        created.append(obj.animation_data.action)
    if clip is not None:
        data.show_background_images = True
        background = data.background_images.new()
        background.source = "MOVIE_CLIP"
        background.clip = clip
    return obj
