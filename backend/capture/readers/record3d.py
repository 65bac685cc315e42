"""Record3D (iPhone / iPad LiDAR) recordings, in the three shapes the app exports:

- ``NAME.r3d``: a zip holding ``metadata`` (JSON), ``rgbd/<i>.jpg`` colour, ``rgbd/<i>.depth``
  (LZFSE-compressed row-major float32 metres, ``dw`` x ``dh``) and ``rgbd/<i>.conf`` (LZFSE-compressed
  uint8 ARKit confidence: 0 low, 1 medium, 2 high). Read in place, without unpacking; decoding
  ``.depth`` needs the ``lzfse`` package.
- the same, unzipped: a folder with ``metadata`` and ``rgbd/``;
- "EXR + JPG": a folder with ``metadata.json``, ``rgb/<i>.jpg`` and ``depth/<i>.exr`` (float32 metres
  in the red channel), plus ``conf/<i>.png`` where the app wrote confidence; ``<i>.jpg`` and ``<i>.exr``
  side by side next to ``metadata.json`` are read too.

``metadata`` gives ``w``, ``h`` (colour size), ``dw``, ``dh`` (depth size), ``K`` (the colour image's
3x3 intrinsics stored column-major, as Apple's simd matrices are) and ``poses``: one
``[qx, qy, qz, qw, tx, ty, tz]`` camera-to-world per frame in ARKit's gravity-aligned world (+Y up) and
ARKit camera axes (x right, y up, z backward), converted to OpenCV here. Frames are loaded at the depth
resolution (colour resampled down, K scaled with it) and depth whose confidence is below
``CaptureConfig.min_confidence`` is dropped.
"""

import json
import zipfile
from pathlib import Path

import numpy as np

from backend.capture.image_io import ArchiveMember
from backend.capture.readers.common import GL_TO_CV, matrix, number, numbered_files, pose_from_quaternion, read_json
from backend.capture.source import CaptureSource, FrameSource
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError

NAME = "record3d"


def _exr_folders(path: Path) -> tuple[Path, Path] | None:
    """(colour folder, depth folder) of an EXR + JPG export, or None when ``path`` is not one."""
    if not (path / "metadata.json").is_file():
        return None
    if (path / "rgb").is_dir() and (path / "depth").is_dir():
        return path / "rgb", path / "depth"
    if next(path.glob("*.exr"), None) is not None:
        return path, path
    return None


def _is_unzipped_r3d(path: Path) -> bool:
    return (path / "metadata").is_file() and (path / "rgbd").is_dir()


def detect(path: Path) -> bool:
    if path.is_file():
        return path.suffix.lower() == ".r3d"
    return path.is_dir() and (_is_unzipped_r3d(path) or _exr_folders(path) is not None)


def _archive_metadata(path: Path) -> tuple[dict, list[str]]:
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            text = archive.read("metadata").decode("utf-8")
    except KeyError:
        raise Fire3DError(f"{path} holds no 'metadata' file: it is not a complete Record3D .r3d export; "
                          "export the recording again.") from None
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise Fire3DError(f"{path} cannot be read as a Record3D .r3d (zip) file ({exc}): export it again.") \
            from None
    try:
        metadata = json.loads(text)
    except json.JSONDecodeError as exc:
        raise Fire3DError(f"{path}:metadata is not valid JSON (line {exc.lineno}: {exc.msg}): export the "
                          "recording again.") from None
    if not isinstance(metadata, dict):
        raise Fire3DError(f"{path}:metadata must hold a JSON object.")
    return metadata, names


def _size(metadata: dict, wkey: str, hkey: str, where: str) -> tuple[int, int]:
    w, h = (number(metadata.get(k), f"{where} key {k!r}") for k in (wkey, hkey))
    if w < 1 or h < 1 or w != int(w) or h != int(h):
        raise Fire3DError(f"{where}: {wkey} x {hkey} = {w} x {h} is not an image size: export the recording again.")
    return int(w), int(h)


def _poses(metadata: dict, where: str) -> np.ndarray:
    poses = metadata.get("poses")
    if not isinstance(poses, list) or not poses:
        raise Fire3DError(f"{where} lists no 'poses': this recording has no camera tracking; record it again "
                          "with the LiDAR (back) camera.")
    raw = matrix(poses, (len(poses), 7), f"{where} 'poses'")
    return pose_from_quaternion(raw[:, 4:7], raw[:, 0:4]) @ GL_TO_CV


def _frame_numbers(names: list[str], where: str, suffix: str) -> list[int]:
    numbers = sorted(int(Path(n).stem) for n in names if Path(n).suffix == suffix and Path(n).stem.isdigit())
    if not numbers:
        raise Fire3DError(f"{where} holds no {suffix} frames: the export is incomplete; export it again.")
    return numbers


def parse(path: Path, options: CaptureConfig) -> CaptureSource:
    exr = _exr_folders(path) if path.is_dir() else None
    if path.is_file():
        try:
            import lzfse  # noqa: F401  (decoded later, per frame; refuse now rather than after reading)
        except ImportError:
            raise Fire3DError(f"{path}: reading Record3D .r3d files needs the 'lzfse' package: run "
                              "pip install -r requirements/backend.txt in the backend environment.") from None
        metadata, names = _archive_metadata(path)
        where = f"{path}:metadata"
    else:
        meta_path = path / ("metadata.json" if exr else "metadata")
        metadata, where = read_json(meta_path, "Record3D metadata"), str(meta_path)
        names = [] if exr else [str(p.relative_to(path)) for p in (path / "rgbd").iterdir()]

    _size(metadata, "w", "h", where)  # the colour size K describes; the loader checks K against the images
    dw, dh = _size(metadata, "dw", "dh", where)
    K = matrix(metadata.get("K"), (9,), f"{where} 'K'").reshape(3, 3).T  # stored column-major
    poses = _poses(metadata, where)

    if exr:
        rgb_dir, depth_dir = exr
        numbers = _frame_numbers([p.name for p in numbered_files(rgb_dir, "*.jpg")], rgb_dir, ".jpg")
        conf_dir = next((path / d for d in ("conf", "confidence") if (path / d).is_dir()), None)

        def files(i):
            return (rgb_dir / f"{i}.jpg", depth_dir / f"{i}.exr",
                    conf_dir / f"{i}.png" if conf_dir is not None else None)
    else:
        numbers = _frame_numbers(names, path, ".jpg")
        has_conf = any(n.endswith(".conf") for n in names)

        def member(name):
            return ArchiveMember(path, name) if path.is_file() else path / name

        def files(i):
            return (member(f"rgbd/{i}.jpg"), member(f"rgbd/{i}.depth"),
                    member(f"rgbd/{i}.conf") if has_conf else None)

    if numbers[-1] >= len(poses):
        raise Fire3DError(f"{where} lists {len(poses)} poses but frame {numbers[-1]} exists: the metadata does "
                          "not belong to these frames; export the recording again.")
    frames = []
    for i in numbers:
        rgb, depth, conf = files(i)
        frames.append(FrameSource(rgb_path=rgb, depth_path=depth, confidence_path=conf, K=K,
                                  T_world_cam=poses[i], raw_shape=(dh, dw),
                                  resize_rgb_to_depth=True, K_scales_with_rgb=True))
    return CaptureSource(root=path, format=NAME, frames=frames)
