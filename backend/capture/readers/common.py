"""Text parsing shared by the readers: every failure becomes a Fire3DError naming the file."""

import json
import logging
import re
from pathlib import Path

import numpy as np

from backend.errors import Fire3DError

log = logging.getLogger("backend.capture")

# OpenGL / ARKit camera axes (x right, y up, z backward) → OpenCV (x right, y down, z forward).
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def read_text(path: Path, what: str = "file") -> str:
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: the capture needs this {what}.")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise Fire3DError(f"{path} cannot be read as text ({exc}): re-export the {what}.") from None


MAX_JSON_DEPTH = 100
"""Deepest nesting a capture's JSON may have (real files are under 10 deep); checked before parsing."""


def json_depth(text: str) -> int:
    """Deepest bracket nesting of a JSON text, without parsing it (brackets inside strings count too)."""
    chars = np.frombuffer(text.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    steps = (chars == ord("[")).astype(np.int32) + (chars == ord("{"))
    steps -= (chars == ord("]")).astype(np.int32) + (chars == ord("}"))
    return int(np.cumsum(steps).max(initial=0))


def read_json(path: Path, what: str = "file") -> dict:
    text = read_text(path, what)
    if json_depth(text) > MAX_JSON_DEPTH:
        raise Fire3DError(f"{path} is nested more than {MAX_JSON_DEPTH} levels deep: it is not a {what}.")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise Fire3DError(f"{path} is not valid JSON (line {exc.lineno}: {exc.msg}): fix or re-export it.") from None
    except RecursionError:
        raise Fire3DError(f"{path} is nested too deeply: it is not a {what}.") from None
    if not isinstance(data, dict):
        raise Fire3DError(f"{path} must hold a JSON object, not {type(data).__name__}.")
    return data


def number(value, where: str) -> float:
    """A finite float from JSON, or an error saying which key is wrong."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise Fire3DError(f"{where} must be a number, got {value!r}.") from None
    if not np.isfinite(x):
        raise Fire3DError(f"{where} must be a finite number, got {value!r}.")
    return x


def matrix(value, shape: tuple[int, ...], where: str) -> np.ndarray:
    """A float64 array of the given shape from nested JSON lists."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise Fire3DError(f"{where} is not a numeric matrix: write it as nested lists of numbers.") from None
    if m.shape != shape:
        raise Fire3DError(f"{where} has shape {m.shape}, expected {shape}.")
    return m


def table(path: Path, what: str, columns: int | None = None) -> np.ndarray:
    """Whitespace/comma separated numbers, one row per line; ``#`` comments and blank lines skipped."""
    rows = []
    for lineno, line in enumerate(read_text(path, what).splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            row = [float(t) for t in re.split(r"[,\s]+", line) if t]
        except ValueError:
            raise Fire3DError(f"{path} line {lineno} is not a row of numbers: {line[:60]!r}. Fix or re-export it.") \
                from None
        if columns is not None and len(row) != columns:
            raise Fire3DError(f"{path} line {lineno} has {len(row)} numbers, expected {columns}: "
                              "the file is truncated or not in the expected layout.")
        rows.append(row)
    if not rows:
        raise Fire3DError(f"{path} holds no numbers: the {what} is empty.")
    if columns is None and len({len(r) for r in rows}) != 1:
        raise Fire3DError(f"{path} has rows of different lengths: the {what} is truncated or corrupt.")
    return np.asarray(rows, dtype=np.float64)


def matrix_file(path: Path, shape: tuple[int, int], what: str) -> np.ndarray:
    """A small matrix stored as text rows (pose.txt, camera-intrinsics.txt); extra rows/cols must not exist."""
    m = table(path, what)
    if m.size == shape[0] * shape[1]:
        return m.reshape(shape)
    if shape == (3, 3) and m.shape == (4, 4):
        return m[:3, :3]  # ScanNet stores K as a 4×4 with an identity border
    raise Fire3DError(f"{path} holds a {m.shape[0]}x{m.shape[1]} table; expected a {shape[0]}x{shape[1]} {what}.")


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def pose_from_quaternion(t, q_xyzw) -> np.ndarray:
    """4×4 from a translation and a (qx, qy, qz, qw) quaternion (normalised here)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_xyzw, dtype=np.float64)
    T = np.tile(np.eye(4), (len(q), 1, 1))
    norms = np.linalg.norm(q, axis=1)
    ok = np.isfinite(norms) & (norms > 1e-9)
    T[~ok] = np.nan  # validation names these frames
    if ok.any():
        T[ok, :3, :3] = Rotation.from_quat(q[ok] / norms[ok, None]).as_matrix()
        T[ok, :3, 3] = np.asarray(t, dtype=np.float64)[ok]
    return T


def frame_number(path: Path) -> int:
    """The last run of digits in a file name: ``frame-000012.color.png`` → 12."""
    digits = re.findall(r"\d+", path.name)
    return int(digits[-1]) if digits else -1


def numbered_files(folder: Path, pattern: str) -> list[Path]:
    """Files matching ``pattern`` sorted by their frame number (so ``10.jpg`` follows ``9.jpg``)."""
    return sorted(folder.glob(pattern), key=lambda p: (frame_number(p), p.name))


def find_upwards(root: Path, names: tuple[str, ...], levels: int = 1) -> Path | None:
    """The first of ``names`` in ``root`` or up to ``levels`` parents (datasets keep calibration beside scenes)."""
    folder = root
    for _ in range(levels + 1):
        for name in names:
            if (folder / name).is_file():
                return folder / name
        folder = folder.parent
    return None
