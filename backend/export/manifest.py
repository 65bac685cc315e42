"""``scene.json``: the scene folder's manifest (DESIGN.md, "Scene folder (output), version 1").

Readers accept and ignore keys they do not know and refuse any other format or version
with a message naming the file.
"""

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend.errors import Fire3DError
from backend.geometry import OBB, is_rigid

SCENE_FORMAT = "fire3d-scene"
SCENE_VERSION = 1
TIMING_KEYS = ("capture", "perception", "reconstruction", "meshing", "uv", "baking", "export", "total")
COLLISION_SHAPES = ("convex_hull", "convex_decomposition", "mesh", "box")


@dataclass
class Physics:
    """Rigid-body settings of one scene object."""

    dynamic: bool
    mass_kg: float
    density_kg_m3: float
    friction: float
    restitution: float
    collision: str
    """One of ``COLLISION_SHAPES``."""
    collision_parts: list[str] | None = None
    """GLBs of convex pieces, relative to the scene folder; only with ``convex_decomposition``."""
    glued_to: list[str] | None = None
    """Ids of objects this one is held to by a fixed joint (both entries list each other): their
    collision shapes overlap too deeply to push apart (fragments of one thing, an item jammed in a
    shelf's piece), so they move as one and do not collide with each other."""

    def to_json(self) -> dict:
        d = {"dynamic": self.dynamic, "mass_kg": self.mass_kg, "density_kg_m3": self.density_kg_m3,
             "friction": self.friction, "restitution": self.restitution, "collision": self.collision}
        if self.collision_parts is not None:
            d["collision_parts"] = list(self.collision_parts)
        if self.glued_to:
            d["glued_to"] = list(self.glued_to)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "Physics":
        return cls(dynamic=bool(d["dynamic"]), mass_kg=float(d["mass_kg"]),
                   density_kg_m3=float(d["density_kg_m3"]), friction=float(d["friction"]),
                   restitution=float(d["restitution"]), collision=str(d["collision"]),
                   collision_parts=d.get("collision_parts"), glued_to=d.get("glued_to"))


@dataclass
class SceneObject:
    """One entry of ``objects``: an object or the background, as Blender imports it."""

    id: str
    kind: str
    """``object`` or ``background``."""
    name: str
    mesh: str
    """GLB path relative to the scene folder (``objects/obj_000.glb``)."""
    pose: np.ndarray
    """(4, 4) object-to-world, after the settle pass."""
    obb: OBB
    """World-space box, moved with the settled pose."""
    confidence: float
    physics: Physics
    settle_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """World translation the settle pass applied to the reconstructed pose (extra key)."""
    observed_share: float | None = None
    """Share (0–1) of the surface a camera saw; the rest was completed (optional key)."""

    def to_json(self) -> dict:
        out = {"id": self.id, "kind": self.kind, "name": self.name, "mesh": self.mesh,
               "pose": np.asarray(self.pose, dtype=np.float64).tolist(), "obb": self.obb.to_json(),
               "confidence": float(self.confidence), "physics": self.physics.to_json(),
               "settle_offset_m": np.asarray(self.settle_offset_m, dtype=np.float64).tolist()}
        if self.observed_share is not None:
            out["observed_share"] = float(self.observed_share)
        return out

    @classmethod
    def from_json(cls, d: dict) -> "SceneObject":
        return cls(id=str(d["id"]), kind=str(d["kind"]), name=str(d["name"]), mesh=str(d["mesh"]),
                   pose=np.asarray(d["pose"], dtype=np.float64), obb=OBB.from_json(d["obb"]),
                   confidence=float(d["confidence"]), physics=Physics.from_json(d["physics"]),
                   settle_offset_m=np.asarray(d.get("settle_offset_m", [0.0, 0.0, 0.0]), dtype=np.float64),
                   observed_share=float(d["observed_share"]) if d.get("observed_share") is not None else None)


def glued_pairs(objects: list[SceneObject]) -> list[tuple[str, str]]:
    """Each pair of ``objects`` held by a fixed joint (``physics.glued_to``) once, as (lower id,
    higher id), in order."""
    ids = {e.id for e in objects}
    return sorted({tuple(sorted((e.id, other))) for e in objects for other in (e.physics.glued_to or [])
                   if other in ids})


@dataclass
class SceneManifest:
    """Everything ``scene.json`` holds."""

    engine: str
    """The engine that made the meshes: ``geometric`` or ``learned`` (``+perception engine`` when
    perception ran another one)."""
    capture: dict
    """``{"path": str, "frames": int, "leveling_rotation": 3×3 list}``."""
    timings_s: dict[str, float]
    """Seconds per stage, keys ``TIMING_KEYS``."""
    objects: list[SceneObject]
    engine_reason: str | None = None
    """Why this engine ran (``auto`` resolved, or what was asked for); optional key."""
    config: dict | None = None
    """The full resolved configuration the job ran with (DESIGN.md's optional ``config``)."""
    cameras: dict | None = None
    """The capture's camera path in the scene's world frame (DESIGN.md's optional ``cameras``):
    ``{"width", "height", "K", "frames": [{"source", "T_world_cam"}]}``."""
    capture_check: dict | None = None
    """The capture check's verdict, ``{"ok": bool, "findings": [sentence, ...]}`` (the full report is
    capture_check.json beside scene.json); optional key."""

    @property
    def background(self) -> SceneObject:
        return next(o for o in self.objects if o.kind == "background")

    def validate(self, where: str = "scene.json") -> None:
        """Raise ``Fire3DError`` unless the manifest satisfies DESIGN.md's rules."""
        def bad(why: str):
            raise Fire3DError(f"{where} is not a valid FIRE3D scene: {why}. Re-export the scene.")

        backgrounds = [o for o in self.objects if o.kind == "background"]
        if len(backgrounds) != 1:
            bad(f"it has {len(backgrounds)} background objects, exactly one is required")
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            bad("object ids repeat")
        if set(self.timings_s) != set(TIMING_KEYS):
            bad(f"timings_s must have exactly the keys {', '.join(TIMING_KEYS)}")
        for o in self.objects:
            if o.kind not in ("object", "background"):
                bad(f"object {o.id} has kind {o.kind!r}")
            if not is_rigid(o.pose):
                bad(f"object {o.id} has a pose that is not a rigid 4×4 transform")
            if o.physics.collision not in COLLISION_SHAPES:
                bad(f"object {o.id} has collision {o.physics.collision!r}")
            if o.kind == "background" and (o.physics.dynamic or o.physics.collision != "mesh"):
                bad("the background must be static (dynamic false) with collision \"mesh\"")

    def to_json(self) -> dict:
        d = {"format": SCENE_FORMAT, "version": SCENE_VERSION, "units": "meters", "up": "+Z",
                "engine": self.engine,
                "capture": {"path": str(self.capture["path"]), "frames": int(self.capture["frames"]),
                            "leveling_rotation": np.asarray(self.capture["leveling_rotation"],
                                                            dtype=np.float64).reshape(3, 3).tolist(),
                            # Beyond DESIGN's keys: the shift that put the floor at z = 0.
                            "leveling_translation": np.asarray(self.capture.get("leveling_translation", np.zeros(3)),
                                                               dtype=np.float64).reshape(3).tolist()},
                "timings_s": {k: float(self.timings_s[k]) for k in TIMING_KEYS},
                "objects": [o.to_json() for o in self.objects]}
        if self.engine_reason is not None:
            d["engine_reason"] = self.engine_reason
        if self.config is not None:
            d["config"] = self.config
        if self.capture.get("estimated") is not None:
            d["capture"]["estimated"] = self.capture["estimated"]
        if self.cameras is not None:
            d["cameras"] = self.cameras
        if self.capture_check is not None:
            d["capture_check"] = self.capture_check
        return d


def write_manifest(manifest: SceneManifest, path: str | os.PathLike) -> None:
    manifest.validate(str(path))
    Path(path).write_text(json.dumps(manifest.to_json(), indent=1) + "\n")


def read_manifest(path: str | os.PathLike) -> SceneManifest:
    """Read ``scene.json`` (or the scene folder holding it); a stage missing from ``timings_s`` reads as 0."""
    path = Path(path)
    if path.is_dir():
        path = path / "scene.json"
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise Fire3DError(f"{path} is missing: point at a FIRE3D scene folder (it holds scene.json).") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Fire3DError(f"{path} cannot be read as JSON ({exc}): re-export the scene.") from exc
    if not isinstance(d, dict) or d.get("format") != SCENE_FORMAT:
        found = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise Fire3DError(f"{path} is not a FIRE3D scene (format {found!r}, expected {SCENE_FORMAT!r}).")
    if d.get("version") != SCENE_VERSION:
        raise Fire3DError(f"{path} is a {SCENE_FORMAT} version {d.get('version')!r} file; this FIRE3D reads "
                          f"version {SCENE_VERSION} only: update FIRE3D or re-export the scene.")
    try:
        manifest = SceneManifest(engine=str(d["engine"]), capture=dict(d["capture"]),
                                 timings_s={k: float(d["timings_s"].get(k, 0.0)) for k in TIMING_KEYS},
                                 objects=[SceneObject.from_json(o) for o in d["objects"]],
                                 engine_reason=d.get("engine_reason"), config=d.get("config"),
                                 cameras=d.get("cameras"), capture_check=d.get("capture_check"))
    except (KeyError, TypeError, ValueError) as exc:
        raise Fire3DError(f"{path} is missing or has a malformed entry ({exc!r}): re-export the scene.") from exc
    manifest.validate(str(path))
    return manifest
