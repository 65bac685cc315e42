"""3D Scanner App (Laan Labs) "All Data" exports: one folder with, per frame ``NNNNN``,

``frame_NNNNN.jpg`` (colour), ``frame_NNNNN.json`` (``intrinsics``: the colour image's 3x3 K as 9
row-major numbers; ``cameraPoseARFrame``: the 4x4 camera-to-world as 16 row-major numbers, in ARKit's
gravity-aligned world (+Y up) and ARKit camera axes (x right, y up, z backward), converted to OpenCV
here; ``time`` in seconds), ``depth_NNNNN.png`` (16-bit millimetres, LiDAR resolution, smaller than
the colour) and ``conf_NNNNN.png`` (0 low, 1 medium, 2 high), next to ``info.json`` and the app's mesh.

Frames are loaded at the depth resolution (colour resampled down, K scaled with it); depth whose
confidence is below ``CaptureConfig.min_confidence`` is dropped. Frames without a depth file (the app
may write depth for fewer frames than colour) are skipped when others have depth.
"""

from pathlib import Path

from backend.capture.readers.common import GL_TO_CV, matrix, number, numbered_files, read_json
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "scanner3d"
DEPTH_SCALE = 1000.0


def detect(path: Path) -> bool:
    return path.is_dir() and next(path.glob("frame_*.json"), None) is not None and \
        next(path.glob("frame_*.jpg"), None) is not None


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    cameras = [p for p in numbered_files(path, "frame_*.json") if p.stem[len("frame_"):].isdigit()]
    if not cameras:
        raise Fire3DError(f"{path} holds no frame_NNNNN.json files: export the scan from 3D Scanner App "
                          "with Share > All Data.")
    with_depth = [p for p in cameras if (path / p.name.replace("frame_", "depth_").replace(".json", ".png")).is_file()]
    frames = []
    for camera in with_depth or cameras:
        data = read_json(camera, "3D Scanner App frame")
        K = matrix(data.get("intrinsics"), (9,), f"{camera} 'intrinsics'").reshape(3, 3)
        pose = matrix(data.get("cameraPoseARFrame"), (16,), f"{camera} 'cameraPoseARFrame'").reshape(4, 4)
        stem = camera.stem[len("frame_"):]
        depth = path / f"depth_{stem}.png"
        confidence = path / f"conf_{stem}.png"
        frames.append(FrameSource(
            rgb_path=path / f"frame_{stem}.jpg",
            depth_path=depth if with_depth else None,
            confidence_path=confidence if with_depth and confidence.is_file() else None,
            K=K, T_world_cam=pose @ GL_TO_CV,
            timestamp=number(data["time"], f"{camera} 'time'") if "time" in data else None,
            resize_rgb_to_depth=True, K_scales_with_rgb=True,
        ))
    return CaptureSource(root=path, format=NAME, frames=frames, depth_scale=DEPTH_SCALE)
