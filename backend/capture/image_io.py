"""Reading and writing the images of a capture, with errors that name the file."""

import os
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from backend.errors import Fire3DError

RGB_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 1 << 26
"""Largest image decoded (64 MP): a header declaring more is refused before any memory is allocated."""
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class ArchiveMember:
    """A file inside a zip archive (Record3D's ``.r3d``), read without unpacking the archive."""

    archive: Path
    name: str

    @property
    def suffix(self) -> str:
        return PurePosixPath(self.name).suffix

    def __str__(self) -> str:
        return f"{self.archive}:{self.name}"

    def read_bytes(self) -> bytes:
        try:
            with zipfile.ZipFile(self.archive) as archive:
                return archive.read(self.name)
        except KeyError:
            raise Fire3DError(f"{self} is missing: the archive lacks a file the capture lists; re-export it.") \
                from None
        except (OSError, zipfile.BadZipFile) as exc:
            raise Fire3DError(f"{self.archive} cannot be read as a zip archive ({exc}): re-export it.") from None


ImagePath = Path | ArchiveMember
"""A file on disk or inside an archive."""


def _exists(path: ImagePath) -> bool:
    if isinstance(path, ArchiveMember):
        return True  # read_bytes names a missing member
    return path.is_file()


def _jpeg_size(blob: bytes) -> tuple[int, int] | None:
    """(width, height) from the first frame header of a JPEG, walking its marker segments."""
    i = 2
    while i + 9 <= len(blob):
        if blob[i] != 0xFF:
            return None
        marker = blob[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_SOF:
            height, width = struct.unpack_from(">HH", blob, i + 5)
            return width, height
        if 0xD0 <= marker <= 0xD9 or marker == 0x01:  # markers without a length
            i += 2
            continue
        i += 2 + struct.unpack_from(">H", blob, i + 2)[0]
    return None


def _check_encoded(path: ImagePath, blob: bytes, what: str) -> None:
    """Refuse a PNG or JPEG that is cut short or declares an absurd size, before decoding it.

    OpenCV decodes a truncated JPEG without an error (the missing rows come out grey) and
    allocates whatever a header declares, so both are checked here on the encoded bytes.
    """
    size = None
    if blob.startswith(_PNG_SIGNATURE):
        if len(blob) >= 24 and blob[12:16] == b"IHDR":
            size = struct.unpack_from(">II", blob, 16)
        if b"IEND" not in blob[-12:]:
            raise Fire3DError(f"{path} is truncated (its PNG stream has no end): re-export that {what}.")
    elif blob.startswith(b"\xff\xd8"):
        size = _jpeg_size(blob)
        if blob.rfind(b"\xff\xd9") < blob.rfind(b"\xff\xda"):  # no end-of-image after the last scan
            raise Fire3DError(f"{path} is truncated (its JPEG data stops before the end of the image): "
                              f"re-export that {what}.")
    if size is not None and (max(size) > MAX_IMAGE_SIDE or size[0] * size[1] > MAX_IMAGE_PIXELS):
        raise Fire3DError(f"{path} declares a {size[0]}x{size[1]} image, larger than the {MAX_IMAGE_SIDE}-pixel, "
                          f"{MAX_IMAGE_PIXELS >> 20} MP limit: downscale the {what}, or check the file is "
                          "not damaged.")


def _imread(path: ImagePath, what: str) -> np.ndarray | None:
    """The fully decoded image (OpenCV's IMREAD_UNCHANGED), checked first by :func:`_check_encoded`; None when
    OpenCV cannot decode it."""
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise Fire3DError(f"{path} cannot be read ({exc.strerror}): check its permissions.") from None
    _check_encoded(path, blob, what)
    try:
        img = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # OpenCV's own size limits, or a decoder that gave up
        raise Fire3DError(f"{path} cannot be decoded as an image ({str(exc).strip().splitlines()[-1]}): "
                          f"re-export that {what}.") from None
    return None if img is None or img.size == 0 else img


def read_raw_buffer(path: ImagePath, dtype, shape: tuple[int, int] | None) -> np.ndarray:
    """A Record3D ``.depth`` / ``.conf`` file: LZFSE-compressed row-major pixels of ``shape`` (H, W)."""
    try:
        import lzfse
    except ImportError:
        raise Fire3DError(f"{path} is LZFSE-compressed and the 'lzfse' package is not installed: run "
                          "pip install -r requirements/backend.txt in the backend environment.") from None
    data = path.read_bytes()
    try:
        pixels = np.frombuffer(lzfse.decompress(data), dtype=dtype)
    except Exception as exc:  # the binding raises a bare error for damaged streams
        raise Fire3DError(f"{path} is not a valid LZFSE stream ({exc}): re-export that frame.") from None
    if shape is None or pixels.size != shape[0] * shape[1]:
        raise Fire3DError(f"{path} holds {pixels.size} pixels but the metadata says the depth map is "
                          f"{'unknown' if shape is None else f'{shape[1]}x{shape[0]}'}: the file and its "
                          "metadata do not match; re-export the recording.")
    return pixels.reshape(shape).copy()


EXR_DEPTH_CHANNELS = ("R", "Y", "Z", "depth", "Depth")
"""Where depth exporters put metres in an EXR: Record3D writes red; others write luminance or Z."""


def read_exr_depth(path: Path) -> np.ndarray:
    """The depth channel of an OpenEXR image as (H, W) float32 (OpenCV's wheels are built without EXR)."""
    try:
        import OpenEXR
    except ImportError:
        raise Fire3DError(f"{path} is an EXR image and the 'openexr' package is not installed: run "
                          "pip install -r requirements/backend.txt in the backend environment.") from None
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = {name: channel.pixels for name, channel in exr.channels().items()}
    except Exception as exc:  # the binding raises RuntimeError / OSError for damaged files
        raise Fire3DError(f"{path} cannot be read as an EXR image ({exc}): re-export that frame.") from None
    name = next((n for n in EXR_DEPTH_CHANNELS if n in channels), None)
    if name is None and len(channels) == 1:
        name = next(iter(channels))
    if name is None:
        raise Fire3DError(f"{path} has channels {', '.join(sorted(channels))} but none holds depth "
                          f"(expected one of {', '.join(EXR_DEPTH_CHANNELS)}): re-export the depth as EXR.")
    return np.asarray(channels[name], dtype=np.float32)


def read_rgb(path: str | os.PathLike | ArchiveMember) -> np.ndarray:
    """An 8-bit sRGB image as (H, W, 3) uint8 RGB."""
    path = path if isinstance(path, ArchiveMember) else Path(path)
    if not _exists(path):
        raise Fire3DError(f"{path} is missing: every frame listed in the capture needs its colour image.")
    img = _imread(path, "colour image")
    if img is None:
        raise Fire3DError(f"{path} cannot be read as an image (truncated or corrupt?): re-export that frame.")
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise Fire3DError(f"{path} is a {img.dtype} image; colour frames must be 8-bit.")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def read_depth(path: str | os.PathLike | ArchiveMember, depth_scale: float, invalid_value: int | None = None,
               raw_shape: tuple[int, int] | None = None) -> np.ndarray:
    """Metric z-depth as (H, W) float32; 0 where invalid.

    Integer images are divided by ``depth_scale`` (stored value per metre); float images
    (.npy, .exr, float TIFF, Record3D .depth of ``raw_shape``) are taken as metres already.
    ``invalid_value`` is a stored value that means "no reading" (e.g. 65535 in 7-Scenes).
    """
    path = path if isinstance(path, ArchiveMember) else Path(path)
    if not _exists(path):
        raise Fire3DError(f"{path} is missing: every frame listed in the capture needs its depth image.")
    if path.suffix.lower() == ".depth":
        raw = read_raw_buffer(path, np.float32, raw_shape)
    elif path.suffix.lower() == ".exr":
        raw = read_exr_depth(path)
    elif path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, mmap_mode="r", allow_pickle=False)  # the header's shape, checked before reading
        except Exception as exc:  # numpy raises several types for a damaged file
            raise Fire3DError(f"{path} cannot be read as a depth array ({exc}): re-export that frame.") from None
        if raw.ndim < 2 or max(raw.shape[:2]) > MAX_IMAGE_SIDE or raw.size > MAX_IMAGE_PIXELS:
            raise Fire3DError(f"{path} holds a depth array of shape {raw.shape}; a depth image is (H, W) with at "
                              f"most {MAX_IMAGE_SIDE} pixels a side: re-export that frame.")
        raw = np.array(raw)
    else:
        raw = _imread(path, "depth image")
        if raw is None:
            raise Fire3DError(f"{path} cannot be read as a depth image (truncated or corrupt?): re-export it.")
    if raw.ndim == 3:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise Fire3DError(f"{path} is not a single-channel depth image (shape {raw.shape}).")
    if np.issubdtype(raw.dtype, np.integer):
        depth = raw.astype(np.float32) / np.float32(depth_scale)
        if invalid_value is not None:
            depth[raw == invalid_value] = 0.0
    elif np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float32)
    else:
        raise Fire3DError(f"{path} has unsupported depth type {raw.dtype}.")
    depth[~np.isfinite(depth)] = 0.0
    depth[depth < 0] = 0.0
    return depth


def read_confidence(path: str | os.PathLike | ArchiveMember, raw_shape: tuple[int, int] | None = None) -> np.ndarray:
    """A per-pixel depth confidence map as stored (ARKit levels: 0 low, 1 medium, 2 high) as (H, W) uint8."""
    path = path if isinstance(path, ArchiveMember) else Path(path)
    if not _exists(path):
        raise Fire3DError(f"{path} is missing: the depth confidence map of this frame is expected there.")
    if path.suffix.lower() == ".conf":
        return read_raw_buffer(path, np.uint8, raw_shape)
    conf = _imread(path, "depth confidence map")
    if conf is None:
        raise Fire3DError(f"{path} cannot be read as a confidence image (truncated or corrupt?): re-export it.")
    if conf.ndim == 3:
        conf = conf[..., 0]
    return conf.astype(np.uint8)


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    path = Path(path)
    ok = cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise Fire3DError(f"could not write {path}: check the folder is writable and has space.")


def write_depth_png(path: str | os.PathLike, depth: np.ndarray, depth_scale: float) -> None:
    """16-bit PNG, value = round(metres × depth_scale); depth beyond the range is dropped (0)."""
    path = Path(path)
    scaled = np.round(depth.astype(np.float64) * depth_scale)
    scaled[(scaled < 0) | (scaled > 65535) | ~np.isfinite(scaled)] = 0
    if not cv2.imwrite(str(path), scaled.astype(np.uint16)):
        raise Fire3DError(f"could not write {path}: check the folder is writable and has space.")


def read_video_frames(path: str | os.PathLike, indices: list[int] | None = None) -> dict[int, np.ndarray]:
    """Decode the given frame indices (all when None) of a video as uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing.")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
    wanted = None if indices is None else set(indices)
    last = None if indices is None else max(indices, default=-1)
    out: dict[int, np.ndarray] = {}
    i = 0
    try:
        while last is None or i <= last:
            ok, img = cap.read()
            if not ok:
                break
            if wanted is None or i in wanted:
                out[i] = np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            i += 1
    finally:
        cap.release()
    if not out:
        raise Fire3DError(f"{path} has no decodable frames (truncated?): re-export the video.")
    if wanted is not None and len(out) < len(wanted):
        missing = sorted(wanted - set(out))
        raise Fire3DError(
            f"{path} ends after {i} frames but frame {missing[0]} was expected: "
            "the video is truncated or does not match its depth/pose files."
        )
    return out


def video_frame_count(path: str | os.PathLike) -> int:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return n


def video_thumbnails(path: str | os.PathLike, make_thumbnail) -> dict[int, np.ndarray]:
    """``make_thumbnail(rgb)`` of every frame of a video, decoding one frame at a time."""
    path = Path(path)
    if not path.is_file():
        raise Fire3DError(f"{path} is missing.")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise Fire3DError(f"{path} cannot be opened as a video: convert it to H.264 MP4 and try again.")
    out: dict[int, np.ndarray] = {}
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            out[len(out)] = make_thumbnail(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not out:
        raise Fire3DError(f"{path} has no decodable frames (truncated?): re-export the video.")
    return out
