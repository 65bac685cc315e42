"""Reader and validation of the scene folder, version 1 (DESIGN.md, "Scene folder").

bpy-free and independent of ``backend/``: the extension must read a scene folder written by
any backend version that speaks format version 1. Unknown keys are ignored; a different
``format`` or ``version`` is refused with a message saying so.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

FORMAT = "fire3d-scene"
VERSION = 1
COLLISION_SHAPES = ("convex_hull", "convex_decomposition", "mesh", "box")
KINDS = ("object", "background")
MAX_OBJECTS = 5000
"""Most objects a scene may hold. Import time grows about linearly (scripts/bench_import.py --scaling:
1,000 objects in about 15 s on a shared 2-core machine); the cap keeps a runaway scene.json from
filling Blender for minutes."""
MAX_SCENE_JSON_BYTES = 256 << 20
MAX_JSON_DEPTH = 64
"""Deepest JSON nesting read (scene.json is about 6 deep); checked before parsing."""


class SceneFormatError(ValueError):
    """A scene folder that cannot be imported; the message names the file and the problem.

    The importer's one user-facing error: GLB problems (``glb.GLBError``) are a subclass, and the
    Blender side turns any other failure of an import into one of these.
    """


def nesting_depth(text: bytes | str) -> int:
    """Deepest bracket nesting of a JSON text, found without parsing it (brackets in strings count too)."""
    if isinstance(text, str):
        text = text.encode("utf-8", "surrogatepass")
    chars = np.frombuffer(text, dtype=np.uint8)
    steps = (chars == ord("[")).astype(np.int32) + (chars == ord("{"))
    steps -= (chars == ord("]")).astype(np.int32) + (chars == ord("}"))
    return int(np.cumsum(steps).max(initial=0))


def check_relative(relative, what: str, where: str) -> str:
    """``relative`` when it is a plain path inside the scene folder: no ``..``, not absolute, not empty."""
    if not isinstance(relative, str) or not relative or "\0" in relative:
        raise SceneFormatError(f"{where}: {what} must be a file path relative to the scene folder, "
                               f"got {relative!r:.80}")
    path = PurePosixPath(relative.replace("\\", "/"))
    if path.is_absolute() or PureWindowsPath(relative).drive or ".." in path.parts:
        raise SceneFormatError(f"{where}: {what} {relative!r:.80} points outside the scene folder; a scene may only "
                               "refer to files inside its own folder")
    return relative


def contained_file(folder: Path, relative: str, what: str, where: str) -> Path | None:
    """``folder/relative`` when it is a file inside ``folder`` (symlinks resolved), None when it is missing."""
    check_relative(relative, what, where)
    path = Path(folder) / relative
    try:
        real, root = path.resolve(), Path(folder).resolve()
        exists = real.is_file()
    except (OSError, RuntimeError):  # a symlink loop
        raise SceneFormatError(f"{where}: {what} {relative!r:.80} cannot be resolved (a symbolic link loop?)") from None
    if real != root and root not in real.parents:
        raise SceneFormatError(f"{where}: {what} {relative!r:.80} is a symbolic link to {real}, outside the scene "
                               "folder; copy the file into the folder instead")
    return path if exists else None


@dataclass
class Physics:
    dynamic: bool
    mass_kg: float
    friction: float
    restitution: float
    collision: str
    collision_parts: list[str] = field(default_factory=list)
    """GLB paths (relative to the scene folder) of convex pieces when ``collision`` is convex_decomposition."""
    glued_to: list[str] = field(default_factory=list)
    """Ids of objects held to this one by a fixed joint (their collision shapes overlap; optional key)."""


@dataclass
class SceneObject:
    id: str
    kind: str
    name: str
    mesh: str
    """GLB path relative to the scene folder (checked: no ``..``, not absolute)."""
    pose: np.ndarray
    """(4, 4) object-to-world, Blender axes (+Z up, metres)."""
    obb: dict | None
    confidence: float
    physics: Physics
    observed_share: float | None = None
    """Share (0–1) of the surface a camera saw; absent in scenes written before it existed."""
    settle_offset_m: np.ndarray | None = None
    """(3,) how far export moved the object to rest it on its support (a piece seen in mid-air is set
    down); absent in scenes written before it existed."""


@dataclass
class CameraPath:
    """The capture's camera over the clip (scene.json ``cameras``), in Blender's world frame."""

    width: int
    height: int
    K: np.ndarray
    """(3, 3) pinhole intrinsics, OpenCV convention."""
    sources: list[str]
    """Per frame: the input image's file name, or ``<video>#<frame index>``."""
    T_world_cam: np.ndarray
    """(N, 4, 4) camera-to-world, OpenCV camera axes (x right, y down, z forward)."""


@dataclass
class SceneManifest:
    folder: Path
    engine: str
    capture_path: str
    timings_s: dict
    objects: list[SceneObject]
    cameras: CameraPath | None = None

    @property
    def clip_name(self) -> str:
        """Name of the captured clip (file or folder name), for the collection name."""
        if self.capture_path:
            return Path(self.capture_path.rstrip("/\\")).stem or self.folder.name
        return self.folder.name


def _number(value, what: str, where: str, low: float = -math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneFormatError(f"{where}: {what} must be a finite number, got {value!r:.60}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number) or number < low:
        shown = repr(value) if len(repr(value)) < 40 else f"{repr(value)[:40]}..."
        bound = f" of at least {low:g}" if low > -math.inf else ""
        raise SceneFormatError(f"{where}: {what} must be a finite number{bound}, got {shown}")
    return number


def _matrix(value, shape: tuple[int, ...], what: str, where: str) -> np.ndarray:
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        matrix = np.zeros(0)
    if matrix.shape != shape or not np.all(np.isfinite(matrix)):
        size = f"{shape[0]} finite numbers" if len(shape) == 1 else f"a {shape[0]}x{shape[1]} matrix of finite numbers"
        raise SceneFormatError(f"{where}: {what} must be {size}")
    return matrix


def _is_rotation(rotation: np.ndarray) -> bool:
    return np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) and abs(np.linalg.det(rotation) - 1.0) <= 1e-4


def parse_obb(obb, where: str) -> dict | None:
    """A checked ``obb`` (center, rotation, extents as plain lists), or None when absent."""
    if obb is None:
        return None
    if not isinstance(obb, dict) or not all(key in obb for key in ("center", "rotation", "extents")):
        raise SceneFormatError(f"{where}: obb must be a JSON object with center, rotation and extents")
    center = _matrix(obb["center"], (3,), "obb.center", where)
    rotation = _matrix(obb["rotation"], (3, 3), "obb.rotation", where)
    extents = _matrix(obb["extents"], (3,), "obb.extents", where)
    if not _is_rotation(rotation):
        raise SceneFormatError(f"{where}: obb.rotation must be a rotation matrix")
    if np.any(extents < 0):
        raise SceneFormatError(f"{where}: obb.extents must not be negative")
    return {"center": center.tolist(), "rotation": rotation.tolist(), "extents": extents.tolist()}


def parse_object(entry: dict, where: str) -> SceneObject:
    """Validate one ``objects`` entry of scene.json (also the payload of an ``object`` event)."""
    if not isinstance(entry, dict):
        raise SceneFormatError(f"{where}: an object entry must be a JSON object")
    missing = [key for key in ("id", "kind", "mesh", "pose", "physics") if key not in entry]
    if missing:
        shown = entry.get("id") if isinstance(entry.get("id"), (str, int)) else "?"
        raise SceneFormatError(f"{where}: object {shown} lacks {', '.join(missing)}")
    obj_id = entry["id"]
    if isinstance(obj_id, bool) or not isinstance(obj_id, (str, int)) or not str(obj_id) or len(str(obj_id)) > 200:
        raise SceneFormatError(f"{where}: an object id must be a short string, got {obj_id!r:.60}")
    obj_id = str(obj_id)
    where = f"{where}, object {obj_id}"
    kind = entry["kind"]
    if kind not in KINDS:
        raise SceneFormatError(f"{where}: kind must be one of {KINDS}, got {kind!r:.60}")
    name = entry.get("name") or obj_id
    if not isinstance(name, (str, int)) or isinstance(name, bool):
        raise SceneFormatError(f"{where}: name must be a string, got {name!r:.60}")
    pose = _matrix(entry["pose"], (4, 4), "pose", where)
    if not _is_rotation(pose[:3, :3]) or not np.allclose(pose[3], [0, 0, 0, 1]):
        raise SceneFormatError(f"{where}: pose must be a rigid transform (rotation + translation)")
    phys = entry["physics"]
    if not isinstance(phys, dict):
        raise SceneFormatError(f"{where}: physics must be a JSON object")
    collision = phys.get("collision", "convex_hull" if kind == "object" else "mesh")
    if collision not in COLLISION_SHAPES:
        raise SceneFormatError(f"{where}: collision must be one of {COLLISION_SHAPES}, got {collision!r:.60}")
    parts = phys.get("collision_parts") or []
    if not isinstance(parts, list):
        raise SceneFormatError(f"{where}: physics.collision_parts must be a list of GLB paths")
    parts = [check_relative(part, "a collision part", where) for part in parts]
    if collision == "convex_decomposition" and not parts:
        raise SceneFormatError(f"{where}: collision is convex_decomposition but collision_parts is empty")
    glued_to = phys.get("glued_to") or []
    if not isinstance(glued_to, list) or not all(isinstance(g, str) for g in glued_to):
        raise SceneFormatError(f"{where}: physics.glued_to must be a list of object ids")
    dynamic = phys.get("dynamic", kind == "object")
    if not isinstance(dynamic, bool):
        raise SceneFormatError(f"{where}: physics.dynamic must be true or false, got {dynamic!r:.60}")
    if kind == "background" and dynamic:
        raise SceneFormatError(f"{where}: the background must not be dynamic")
    physics = Physics(
        dynamic=dynamic,
        mass_kg=_number(phys.get("mass_kg", 1.0), "physics.mass_kg", where, 0.0),
        friction=_number(phys.get("friction", 0.5), "physics.friction", where, 0.0),
        restitution=_number(phys.get("restitution", 0.0), "physics.restitution", where, 0.0),
        collision=collision,
        collision_parts=parts,
        glued_to=glued_to,
    )
    if dynamic and physics.mass_kg <= 0:
        raise SceneFormatError(f"{where}: physics.mass_kg must be positive for a dynamic object")
    return SceneObject(
        id=obj_id,
        kind=kind,
        name=str(name)[:200],
        mesh=check_relative(entry["mesh"], "mesh", where),
        pose=pose,
        obb=parse_obb(entry.get("obb"), where),
        confidence=_number(entry.get("confidence", 1.0), "confidence", where),
        physics=physics,
        observed_share=(_number(entry["observed_share"], "observed_share", where)
                        if entry.get("observed_share") is not None else None),
        settle_offset_m=(_matrix(entry["settle_offset_m"], (3,), "settle_offset_m", where)
                         if entry.get("settle_offset_m") is not None else None),
    )


def read_scene(folder: str | Path) -> SceneManifest:
    """Read and validate ``folder/scene.json``; every referenced GLB must be a file inside ``folder``."""
    folder = Path(folder)
    path = folder / "scene.json"
    if not path.is_file():
        raise SceneFormatError(f"{path} not found; choose a FIRE3D scene folder (it contains scene.json)")
    try:
        if path.stat().st_size > MAX_SCENE_JSON_BYTES:
            raise SceneFormatError(f"{path} is larger than {MAX_SCENE_JSON_BYTES >> 20} MB; it is not a FIRE3D scene")
        text = path.read_bytes()
        if nesting_depth(text) > MAX_JSON_DEPTH:
            raise SceneFormatError(f"{path} is nested more than {MAX_JSON_DEPTH} levels deep; it is not a FIRE3D scene")
        data = json.loads(text.decode("utf-8"))
    except RecursionError:
        raise SceneFormatError(f"{path} is nested too deeply; it is not a FIRE3D scene") from None
    except (OSError, ValueError) as exc:
        if isinstance(exc, SceneFormatError):
            raise
        raise SceneFormatError(f"{path} is not readable JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else f"a JSON {type(data).__name__}"
        raise SceneFormatError(f"{path} is not a FIRE3D scene (format is {found!r:.60}, not {FORMAT!r})")
    if data.get("version") != VERSION or isinstance(data.get("version"), bool):
        raise SceneFormatError(
            f"{path} is scene format version {data.get('version')!r:.60}; this extension reads version {VERSION}. "
            "Update the extension or re-export the scene"
        )
    if data.get("units", "meters") != "meters" or data.get("up", "+Z") != "+Z":
        raise SceneFormatError(f"{path}: units must be meters and up +Z")
    entries = data.get("objects")
    if not isinstance(entries, list):
        raise SceneFormatError(f"{path}: objects must be a list")
    if len(entries) > MAX_OBJECTS:
        raise SceneFormatError(f"{path} lists {len(entries)} objects; the importer takes at most {MAX_OBJECTS}. "
                               "Split the scene, or reconstruct it with fewer objects")
    objects = [parse_object(entry, str(path)) for entry in entries]
    ids = [obj.id for obj in objects]
    if len(set(ids)) != len(ids):
        raise SceneFormatError(f"{path}: object ids are not unique")
    backgrounds = sum(obj.kind == "background" for obj in objects)
    if backgrounds != 1:
        raise SceneFormatError(f"{path}: a scene has exactly one background object, found {backgrounds}")
    for obj in objects:
        for what, rel in [("mesh", obj.mesh), *(("a collision part", part) for part in obj.physics.collision_parts)]:
            if contained_file(folder, rel, what, f"{path}, object {obj.id}") is None:
                raise SceneFormatError(f"{path}: {rel} (object {obj.id}) is missing from the scene folder")
    capture = data.get("capture") if isinstance(data.get("capture"), dict) else {}
    timings = data.get("timings_s") if isinstance(data.get("timings_s"), dict) else {}
    timings = {str(k): float(v) for k, v in timings.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e300}
    return SceneManifest(
        folder=folder,
        engine=str(data.get("engine", ""))[:100],
        capture_path=str(capture.get("path") or ""),
        timings_s=timings,
        objects=objects,
        cameras=parse_cameras(data.get("cameras"), str(path)),
    )


def parse_cameras(block, where: str) -> CameraPath | None:
    """scene.json's optional ``cameras``; None when absent, an error naming the key when malformed."""
    if block is None:
        return None
    try:
        width, height = int(block["width"]), int(block["height"])
        K = np.asarray(block["K"], dtype=np.float64)
        frames = block["frames"]
        sources = [str(f.get("source", "")) for f in frames]
        poses = np.asarray([f["T_world_cam"] for f in frames], dtype=np.float64)
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise SceneFormatError(f"{where}: cameras is malformed ({exc!r:.80}); re-export the scene") from None
    if (not 1 <= width <= 65536 or not 1 <= height <= 65536 or K.shape != (3, 3) or not np.all(np.isfinite(K))
            or K[0, 0] <= 0 or poses.shape != (len(sources), 4, 4) or not np.all(np.isfinite(poses))):
        raise SceneFormatError(f"{where}: cameras needs width, height, a 3x3 K and a 4x4 T_world_cam per frame")
    return CameraPath(width, height, K, sources, poses)
