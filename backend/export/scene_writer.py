"""Write and read the scene folder (DESIGN.md, "Scene folder (output), version 1").

```
scene.json
objects/obj_000.glb ...   one GLB per object, in its object frame
objects/background.glb
scene.glb                 (optional) everything assembled in world space
```

``write_scene`` writes into the folder it is given (absent or empty); the entry that called it
owns atomicity (:func:`backend.output.output_folder`). As each object's GLB is complete, its
scene.json entry goes to ``job.object_written`` with the absolute paths of its files, so a
client can import it while the rest is still being written.
"""

import os
import re
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from backend.errors import Fire3DError
from backend.export.collision import (
    VhacdWorkers,
    convex_pieces,
    corner_pads,
    overlapping_concave,
    standing_hull,
    tips_over,
    voxel_pieces,
)
from backend.export.config import PhysicsConfig
from backend.export.gltf import PngCache, TexturedMesh, read_glb, write_assembled_glb, write_mesh_glb
from backend.export.manifest import TIMING_KEYS, SceneManifest, SceneObject, read_manifest, write_manifest
from backend.export.physics import background_physics, object_physics, welded_mesh
from backend.export.settle import rest_collision_shapes, settle_scene
from backend.geometry import OBB, is_rigid
from backend.meshing.observed import observed_share
from backend.meshing.types import ObjectAsset

_SAFE_ID = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check_assets(assets: list[ObjectAsset]) -> None:
    backgrounds = [a for a in assets if a.kind == "background"]
    if len(backgrounds) != 1:
        raise ValueError(f"a scene needs exactly one background asset, got {len(backgrounds)}")
    ids = [a.id for a in assets]
    if len(set(ids)) != len(ids):
        raise ValueError(f"asset ids repeat: {ids}")
    for a in assets:
        if not _SAFE_ID.match(a.id):
            raise ValueError(f"asset id {a.id!r} is not usable as a file name")
        if a.kind not in ("object", "background"):
            raise ValueError(f"asset {a.id} has kind {a.kind!r}")
        if not is_rigid(a.pose):
            raise ValueError(f"asset {a.id} has a pose that is not a rigid 4×4 transform")


def _stage_timings(timings: dict[str, float], export_s: float) -> dict[str, float]:
    """All of TIMING_KEYS: missing stages are 0; ``total`` is the caller's total so far (or the
    sum of the stages) plus the export time measured here."""
    unknown = set(timings) - set(TIMING_KEYS)
    if unknown:
        raise ValueError(f"unknown timing keys {sorted(unknown)}; known: {TIMING_KEYS}")
    out = {k: float(timings.get(k, 0.0)) for k in TIMING_KEYS}
    out["export"] = export_s
    before = timings.get("total", sum(v for k, v in out.items() if k not in ("export", "total")))
    out["total"] = float(before) + export_s
    return out


def _collision_mesh(name: str, piece) -> TexturedMesh:
    """A convex collision piece as a GLB mesh: untextured (grey), never rendered."""
    grey = np.full((4, 4, 3), 128, np.uint8)
    return TexturedMesh(name, np.asarray(piece.vertices, np.float32), np.asarray(piece.faces),
                        np.zeros((len(piece.vertices), 2), np.float32), grey, grey)


def _display_name(asset: ObjectAsset) -> str:
    if asset.name:
        return asset.name
    return "background" if asset.kind == "background" else asset.id.replace("obj_", "object_", 1)


def _existing_folder(out_dir: str | os.PathLike) -> Path:
    """``out_dir``, created if absent; it may hold only what earlier stages of the job wrote (the capture check)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if (out_dir / "scene.json").exists() or (out_dir / "objects").exists():
        raise ValueError(f"{out_dir} already holds a scene; write_scene writes a new one into a job's own folder")
    return out_dir


@dataclass
class PhysicsPlan:
    """What export needs from the geometry alone: settling offsets, collision shapes and glued pairs."""

    offsets: dict[str, np.ndarray]
    """Per asset id, the world translation that rests it on its support."""
    welded: dict[str, trimesh.Trimesh]
    """Per object id, its closed surface (:func:`welded_mesh`)."""
    pieces: dict[str, list[trimesh.Trimesh]]
    """Per object id that needs more than its hull: its convex collision pieces (object frame)."""
    glued: dict[str, list[str]]
    """Per object id, the ids it is held to by a fixed joint (``physics.glue``)."""


def plan_physics(assets: list[ObjectAsset], physics: PhysicsConfig | None = None, settle: bool = True,
                 job=None, report: bool = True, vhacd: VhacdWorkers | None = None) -> PhysicsPlan:
    """Settle the assets and choose their collision shapes. Reads only their closed surfaces, so it can
    run while they are unwrapped and baked (then with ``report`` off: ``job`` only for cancellation, the
    progress shown stays the baking's). ``vhacd``: V-HACD children the job started ahead of time."""
    physics = physics or PhysicsConfig()
    welded = {a.id: welded_mesh(a.vertices, a.faces) for a in assets if a.kind == "object"}
    settled = settle_scene(assets, welded=welded) if settle else None
    offsets = settled.offsets if settled else {a.id: np.zeros(3) for a in assets}
    pieces = {}
    if physics.decompose_overlapping:
        concave = overlapping_concave(assets, offsets, welded)
        if concave and job is not None and report:
            job.report("export", 0.0, f"convex pieces for {len(concave)} objects whose hulls overlap a neighbour")
        meshes = [welded[i] for i in concave]
        found = (voxel_pieces(meshes, physics.decomposition_resolution, job=job) if physics.decomposition == "voxel"
                 else convex_pieces(meshes, physics.decomposition_resolution, job=job, workers=vhacd))
        pieces = dict(zip(concave, found, strict=True))
    if physics.stand_on_footprint:
        mass = {a.id: object_physics(welded[a.id], a.obb.extents, physics).mass_kg for a in assets if a.id in welded}
        load = _load_on(assets, settled, mass) if settled else {}
        for asset in assets:
            if asset.id in welded and tips_over(welded[asset.id], asset.obb.extents, mass_kg=mass[asset.id],
                                                load=load.get(asset.id, [])):
                if asset.id in pieces:  # a table over a stool whose far legs no camera saw
                    pieces[asset.id] += corner_pads(welded[asset.id].vertices, asset.obb.extents)
                else:
                    pieces[asset.id] = [standing_hull(welded[asset.id].vertices, asset.obb.extents)]
    glued: dict[str, list[str]] = {}
    if settled:  # what the solver collides is the hulls and pieces, not the meshes the settle pass separated
        # a hull's own vertices: the same convex shape for the solver as all the mesh's, a tenth the points
        resting = rest_collision_shapes(assets, offsets, {i: [p.vertices for p in pieces[i]] if i in pieces
                                                          else [welded[i].convex_hull.vertices] for i in welded})
        offsets = resting.offsets
        # glued: overlapping too deeply to push apart, or perched where they would tip off their support
        pairs = [g[:2] for g in resting.glued] + settled.perched if physics.glue else []
        for a, b in sorted({tuple(sorted(pair)) for pair in pairs}):
            glued.setdefault(a, []).append(b)
            glued.setdefault(b, []).append(a)
    return PhysicsPlan(offsets, welded, pieces, glued)


def _load_on(assets: list[ObjectAsset], settled, mass: dict[str, float]) -> dict[str, list[tuple[np.ndarray, float]]]:
    """Per object id, what rests on it: per item standing on it, (the centre of mass of that item and
    of everything stacked on the item, as xy in the holder's frame; their mass in kg). ``mass``: kg per
    object id. Blender puts a body's centre of mass at its origin (the bottom centre of its box)."""
    by_id = {a.id: a for a in assets}
    on: dict[str, list[str]] = {}
    for item_id, holder_id in settled.supports.items():
        if holder_id in mass and item_id in mass:
            on.setdefault(holder_id, []).append(item_id)
    stacks: dict[str, tuple[np.ndarray, float]] = {}

    def stack(i: str, below: frozenset) -> tuple[np.ndarray, float]:
        """World centre of mass and mass of ``i`` and all that rests on it (a box on a tray on a table)."""
        if i not in stacks:
            kg = mass[i]
            moment = (np.asarray(by_id[i].pose, np.float64)[:3, 3] + settled.offsets[i]) * kg
            for j in on.get(i, []):
                if j not in below:  # settling never stacks in a loop; guard anyway
                    centre, above = stack(j, below | {j})
                    moment, kg = moment + centre * above, kg + above
            stacks[i] = (moment / kg, kg)
        return stacks[i]

    load: dict[str, list[tuple[np.ndarray, float]]] = {}
    for holder_id, items in on.items():
        to_local = np.linalg.inv(np.asarray(by_id[holder_id].pose, np.float64))
        for item_id in items:
            centre, kg = stack(item_id, frozenset({holder_id, item_id}))
            local = to_local @ np.r_[centre - settled.offsets[holder_id], 1.0]
            load.setdefault(holder_id, []).append((local[:2], kg))
    return load


def write_scene(assets: list[ObjectAsset], out_dir: str | os.PathLike, *, engine: str, capture_info: dict,
                timings: dict[str, float], physics: PhysicsConfig | None = None, settle: bool = True,
                scene_glb: bool = True, engine_reason: str | None = None, config: dict | None = None,
                cameras: dict | None = None, capture_check: dict | None = None, usd: str = "none",
                physics_plan: PhysicsPlan | Future | None = None, job=None) -> Path:
    """Write the scene folder ``out_dir`` (absent or empty) and return the path of its ``scene.json``.

    ``capture_info``: ``{"path", "frames", "leveling_rotation" (3×3, identity if absent)}``.
    ``timings``: seconds per stage so far (keys of ``TIMING_KEYS``; export is measured here).
    ``config``: the job's full resolved configuration, recorded in scene.json.
    ``cameras``: the capture's camera path (:func:`camera_path`), recorded in scene.json.
    ``capture_check``: ``{"ok", "findings"}`` of the capture check, recorded in scene.json.
    ``usd``: ``usdc`` or ``usdz`` also writes the scene as a USD stage (:mod:`backend.export.usd`).
    ``physics_plan``: :func:`plan_physics` of these assets with ``physics`` and ``settle`` when it was
    made already, or the future of one being made (while unwrapping and baking; waiting for it counts as export);
    else it is made here.
    """
    start = time.perf_counter()
    _check_assets(assets)
    physics = physics or PhysicsConfig()
    capture = {"path": str(capture_info["path"]), "frames": int(capture_info["frames"]),
               "leveling_rotation": np.asarray(capture_info.get("leveling_rotation", np.eye(3)), dtype=np.float64),
               "leveling_translation": np.asarray(capture_info.get("leveling_translation", np.zeros(3)),
                                                  dtype=np.float64)}
    if capture_info.get("estimated") is not None:  # RGB-only input: how poses, depth and scale were estimated
        capture["estimated"] = capture_info["estimated"]
    folder = _existing_folder(out_dir)
    # The textures and meshes are final: their GLBs are written while a plan made beside unwrapping and
    # baking may still be running (they are in the object frame: settling only moves their poses).
    pngs = PngCache()
    pngs.encode_all([im for a in assets for im in (a.base_color, a.metallic_roughness)])
    (folder / "objects").mkdir()
    meshes, mesh_paths = [], []
    for asset in assets:
        mesh = TexturedMesh(_display_name(asset), asset.vertices, asset.faces, asset.uvs, asset.base_color,
                            asset.metallic_roughness, asset.normals, observed=asset.observed)
        mesh_paths.append("objects/background.glb" if asset.kind == "background" else f"objects/{asset.id}.glb")
        write_mesh_glb(folder / mesh_paths[-1], mesh, extras={"fire3d_id": asset.id}, pngs=pngs)
        meshes.append(mesh)
    plan = physics_plan.result() if isinstance(physics_plan, Future) else physics_plan
    plan = plan or plan_physics(assets, physics, settle, job=job)
    offsets, welded, pieces, glued = plan.offsets, plan.welded, plan.pieces, plan.glued

    entries = []
    for asset, mesh_path in zip(assets, mesh_paths, strict=True):
        if job is not None:
            job.report("export", len(entries) / max(len(assets), 1), _display_name(asset))
        offset = offsets[asset.id]
        pose = np.asarray(asset.pose, dtype=np.float64).copy()
        pose[:3, 3] += offset
        name = _display_name(asset)
        body = (background_physics(physics) if asset.kind == "background"
                else object_physics(welded[asset.id], asset.obb.extents, physics))
        body.glued_to = glued.get(asset.id)
        if asset.id in pieces:
            body.collision, body.collision_parts = "convex_decomposition", []
            for k, piece in enumerate(pieces[asset.id]):
                part_path = f"objects/{asset.id}_collision_{k:02d}.glb"
                write_mesh_glb(folder / part_path, _collision_mesh(f"{name}_collision_{k:02d}", piece), pngs=pngs)
                body.collision_parts.append(part_path)
        entry = SceneObject(id=asset.id, kind=asset.kind, name=name, mesh=mesh_path, pose=pose,
                            obb=OBB(asset.obb.center + offset, asset.obb.rotation, asset.obb.extents),
                            confidence=float(asset.confidence), physics=body, settle_offset_m=offset,
                            observed_share=None if asset.observed is None else round(
                                observed_share(asset.vertices, asset.faces, asset.observed), 4))
        entries.append(entry)
        if job is not None:
            job.object_written(entry.to_json(), folder)
    if scene_glb:
        write_assembled_glb(folder / "scene.glb", meshes, [e.pose for e in entries], pngs=pngs)
    manifest = SceneManifest(engine=engine, capture=capture, objects=entries,
                             timings_s=_stage_timings(timings, time.perf_counter() - start),
                             engine_reason=engine_reason, config=config, cameras=cameras,
                             capture_check=capture_check)
    write_manifest(manifest, folder / "scene.json")
    if usd != "none":
        from backend.export.usd import write_usd

        write_usd(folder, folder / f"scene.{usd}")
    return folder.absolute() / "scene.json"


def camera_path(capture) -> dict | None:
    """scene.json's ``cameras``: every frame's pose in the (levelled) world frame and where it came from,
    so Blender can rebuild the capture's camera as an animated camera. None when frames differ in
    size or intrinsics (one Blender camera cannot follow them)."""
    frames = capture.frames
    if not frames or any(f.K is None or f.T_world_cam is None for f in frames):
        return None
    first = frames[0]
    if any(f.width != first.width or f.height != first.height or not np.allclose(f.K, first.K) for f in frames):
        return None
    return {"width": first.width, "height": first.height, "K": np.asarray(first.K, dtype=np.float64).tolist(),
            "frames": [{"source": f.source or Path(f.name).name,
                        "T_world_cam": np.asarray(f.T_world_cam, dtype=np.float64).tolist()} for f in frames]}


def read_scene(path: str | os.PathLike) -> SceneManifest:
    """The manifest of a scene folder (or its scene.json), checking every mesh it names exists."""
    path = Path(path)
    scene_json = path / "scene.json" if path.is_dir() else path
    manifest = read_manifest(scene_json)
    for entry in manifest.objects:
        if not (scene_json.parent / entry.mesh).is_file():
            raise Fire3DError(f"{scene_json.parent / entry.mesh} is missing (listed for {entry.id} in {scene_json}): "
                              "the scene folder is incomplete; re-export it.")
    return manifest


def load_object_glb(path: str | os.PathLike) -> TexturedMesh:
    """The mesh of an object (or background) GLB, in its object frame (+Z up), with its textures."""
    meshes = read_glb(path)
    if len(meshes) != 1:
        raise Fire3DError(f"{path} holds {len(meshes)} meshes; an object GLB holds exactly one: re-export the scene.")
    return meshes[0]
