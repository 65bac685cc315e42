"""Helpers the Blender tests run in the *backend* environment (trimesh lives there, not in bpy's).

    python tests/blender/backend_helpers.py make-scene OUT [--objects N] [--texture T] [--detailed]
        A settled scene folder per DESIGN.md: a floor slab (background, top at z = 0) and
        textured boxes and cylinders resting on it, plus one L-shaped object with convex
        collision parts. GLBs are written with trimesh, per DESIGN.md (+Y up on disk).
    python tests/blender/backend_helpers.py make-exported-scene OUT [--objects N] [--texture T]
        The same kind of room written by the real exporter (backend.export.write_scene, which
        settles the objects); exits 3 when that module is not available.
    python tests/blender/backend_helpers.py world-vertices SCENE OUT.npz
        Every object's GLB read by trimesh, mapped to the object frame and placed by its pose:
        an independent reference for the Blender importer.
    python tests/blender/backend_helpers.py tracked-room OUT
        A textured synthetic room (backend.eval.synth) in OUT/room, its frames as an image
        sequence OUT/plate/0001.png ..., and OUT/markers.json: points seen on the room's surfaces
        and where each frame sees them unoccluded (pixels, OpenCV), for Blender's camera solver.
    python tests/blender/backend_helpers.py score-cameras ROOM SCENE
        ATE (cm, after Sim(3) alignment) and scale error (%) of scene.json's camera path
        against the room's true poses, as JSON.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository, for backend.export
GLTF_FROM_OBJECT = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def _texture(rng, size: int, roughness: float, metallic: float):
    base = (rng.random((size // 16, size // 16, 3)) * 200 + 30).astype(np.uint8)
    base = np.kron(base, np.ones((16, 16, 1), dtype=np.uint8))
    mr = np.zeros((size, size, 3), dtype=np.uint8)
    mr[..., 1] = int(roughness * 255)
    mr[..., 2] = int(metallic * 255)
    return base, mr


def _object_mesh(kind: str, extents) -> trimesh.Trimesh:
    """Mesh in the object frame: origin at the bottom centre, +Z up."""
    if kind == "ellipsoid":  # 20 480 faces: the size of a reconstructed object at its face budget
        mesh = trimesh.creation.icosphere(subdivisions=5)
        mesh.apply_scale(np.asarray(extents) / 2)
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=extents[0] / 2, height=extents[2], sections=24)
    else:
        mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation([0, 0, extents[2] / 2])
    return mesh


def _planar_uv(vertices: np.ndarray) -> np.ndarray:
    span = np.maximum(np.ptp(vertices, axis=0), 1e-6)
    uv = (vertices - vertices.min(axis=0)) / span
    return np.stack([uv[:, 0] * 0.7 + uv[:, 2] * 0.3, uv[:, 1] * 0.7 + uv[:, 2] * 0.3], axis=1).clip(0, 1)


def _write_glb(path: Path, mesh: trimesh.Trimesh, base, mr) -> None:
    from PIL import Image

    gltf_mesh = mesh.copy()
    gltf_mesh.apply_transform(GLTF_FROM_OBJECT)
    material = trimesh.visual.material.PBRMaterial(
        name=path.stem,
        baseColorTexture=Image.fromarray(base),
        metallicRoughnessTexture=Image.fromarray(mr),
        metallicFactor=1.0,
        roughnessFactor=1.0,
    )
    gltf_mesh.visual = trimesh.visual.TextureVisuals(uv=_planar_uv(mesh.vertices), material=material)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gltf_mesh.export(file_type="glb"))


def _yaw_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [x, y, z]
    return pose


def make_scene(out: Path, n_objects: int, texture: int, detailed: bool = False) -> None:
    rng = np.random.default_rng(7)
    out.mkdir(parents=True, exist_ok=True)
    entries = []

    def add(obj_id, kind, name, mesh, pose, physics, parts=()):
        base, mr = _texture(rng, texture, roughness=float(rng.uniform(0.3, 0.9)), metallic=0.0)
        rel = f"objects/{obj_id}.glb"
        _write_glb(out / rel, mesh, base, mr)
        part_paths = []
        for k, part in enumerate(parts):
            part_rel = f"objects/{obj_id}_part{k}.glb"
            _write_glb(out / part_rel, part, base[:16, :16], mr[:16, :16])
            part_paths.append(part_rel)
        if part_paths:
            physics = dict(physics, collision_parts=part_paths)
        extents = mesh.extents
        entries.append(
            {
                "id": obj_id, "kind": kind, "name": name, "mesh": rel, "pose": pose.tolist(),
                "obb": {"center": (pose[:3, 3] + pose[:3, :3] @ [0, 0, extents[2] / 2]).tolist(),
                        "rotation": pose[:3, :3].tolist(), "extents": extents.tolist()},
                "confidence": float(rng.uniform(0.6, 1.0)),
                "physics": physics,
            }
        )

    floor = trimesh.creation.box(extents=[6.0, 6.0, 0.1])
    floor.apply_translation([0, 0, 0.05])
    add("background", "background", "background", floor, _yaw_pose(0, 0, -0.1, 0),
        {"dynamic": False, "mass_kg": 0.0, "friction": 0.8, "restitution": 0.0, "collision": "mesh"})
    side = int(np.ceil(np.sqrt(n_objects)))
    for i in range(n_objects):
        x, y = (i % side - (side - 1) / 2) * 1.0, (i // side - (side - 1) / 2) * 1.0
        pose = _yaw_pose(x, y, 0.0, float(rng.uniform(-np.pi, np.pi)))
        obj_id, name = f"obj_{i:03d}", f"object_{i:03d}"
        physics = {"dynamic": True, "density_kg_m3": 500.0, "friction": 0.6, "restitution": 0.1}
        if i == 0:  # an L-shaped object with a compound collision of two convex boxes
            low = _object_mesh("box", [0.6, 0.3, 0.2])
            high = _object_mesh("box", [0.2, 0.3, 0.3])
            high.apply_translation([0.2, 0, 0.2])
            mesh = trimesh.util.concatenate([low, high])
            add(obj_id, "object", name, mesh, pose,
                dict(physics, mass_kg=8.0, collision="convex_decomposition"), parts=(low, high))
            continue
        kind = "ellipsoid" if detailed else "cylinder" if i % 3 == 2 else "box"
        extents = rng.uniform([0.2, 0.2, 0.1], [0.5, 0.4, 0.4])
        if kind == "cylinder":
            extents[1] = extents[0]
        mesh = _object_mesh(kind, extents)
        mass = float(500.0 * mesh.volume)
        add(obj_id, "object", name, mesh, pose,
            dict(physics, mass_kg=mass, collision="box" if i % 5 == 4 else "convex_hull"))
    scene = {
        "format": "fire3d-scene", "version": 1, "units": "meters", "up": "+Z", "engine": "geometric",
        "capture": {"path": "/captures/test_room", "frames": 0, "leveling_rotation": np.eye(3).tolist()},
        "timings_s": {"capture": 0.1, "perception": 0.2, "reconstruction": 0.3, "export": 0.05, "total": 0.65},
        "objects": entries,
    }
    (out / "scene.json").write_text(json.dumps(scene, indent=1))


def make_exported_scene(out: Path, n_objects: int, texture: int) -> int:
    try:
        from backend.export.plain_asset import asset_from_mesh
        from backend.export.scene_writer import write_scene
    except ImportError as exc:
        print(f"backend.export is not available: {exc}", file=sys.stderr)
        return 3
    rng = np.random.default_rng(11)
    floor = trimesh.creation.box(extents=[6.0, 6.0, 0.1])
    floor.apply_translation([0, 0, 0.05])
    assets = [asset_from_mesh(floor, _yaw_pose(0, 0, -0.1, 0), "background", kind="background",
                              color=(150, 150, 150), texture_size=texture)]
    side = int(np.ceil(np.sqrt(n_objects)))
    for i in range(n_objects):
        kind = "cylinder" if i % 3 == 2 else "box"
        extents = rng.uniform([0.2, 0.15, 0.1], [0.5, 0.4, 0.4])
        if kind == "cylinder":
            extents[1] = extents[0]
        pose = _yaw_pose((i % side - (side - 1) / 2) * 1.0, (i // side - (side - 1) / 2) * 1.0, 0.0,
                         float(rng.uniform(-np.pi, np.pi)))
        assets.append(asset_from_mesh(_object_mesh(kind, extents), pose, f"obj_{i:03d}",
                                      color=tuple(int(c) for c in rng.integers(40, 220, 3)), texture_size=texture,
                                      confidence=float(rng.uniform(0.6, 1.0))))
        assets[-1].observed = (assets[-1].vertices[:, 2] > extents[2] / 2).astype(np.float32)  # "seen" top half
    from backend.geometry import look_at

    # A video's camera circling the room, every 10th frame of it (what scene.json's "cameras" records).
    eyes = [(3.0 * np.cos(a), 3.0 * np.sin(a), 1.5) for a in np.linspace(0, np.pi, 5)]
    cameras = {"width": 320, "height": 240, "K": [[250.0, 0, 150.0], [0, 250.0, 125.0], [0, 0, 1]],
               "frames": [{"source": f"exported_room.mp4#{10 * i}", "T_world_cam": look_at(eye, [0, 0, 0.3]).tolist()}
                          for i, eye in enumerate(eyes)]}
    write_scene(assets, out, engine="geometric", capture_info={"path": "/captures/exported_room", "frames": 5},
                timings={"capture": 0.1, "perception": 0.2, "reconstruction": 0.3, "meshing": 0.1, "uv": 0.1,
                         "baking": 0.1}, cameras=cameras)
    return 0


def make_tucked_scene(out: Path, hulls_only: bool) -> None:
    """A desk (a top on two side panels) with a stool pushed under it, written by the real exporter;
    ``hulls_only`` turns off the convex pieces that keep the desk's hull out of the stool's space."""
    from backend.export.config import PhysicsConfig
    from backend.export.plain_asset import asset_from_mesh
    from backend.export.scene_writer import write_scene

    def standing(extents, x=0.0, z=0.0):
        return trimesh.creation.box(extents=extents).apply_translation([x, 0.0, z + extents[2] / 2])

    floor = standing([6.0, 6.0, 0.1])
    desk = trimesh.boolean.union([standing([1.2, 0.6, 0.04], z=0.71), standing([0.04, 0.6, 0.72], x=-0.58),
                                  standing([0.04, 0.6, 0.72], x=0.58)], engine="manifold")
    stool = standing([0.35, 0.35, 0.45])
    assets = [asset_from_mesh(floor, _yaw_pose(0, 0, -0.1, 0), "background", kind="background", texture_size=32),
              asset_from_mesh(desk, _yaw_pose(0, 0, 0, 0.3), "obj_000", texture_size=32),
              asset_from_mesh(stool, _yaw_pose(0.05, 0.02, 0, 0.5), "obj_001", texture_size=32)]
    write_scene(assets, out, engine="geometric", capture_info={"path": "/captures/tucked", "frames": 1}, timings={},
                physics=PhysicsConfig(decompose_overlapping=not hulls_only), scene_glb=False)


def world_vertices(scene_dir: Path, out: Path) -> None:
    scene = json.loads((scene_dir / "scene.json").read_text())
    arrays = {}
    for entry in scene["objects"]:
        loaded = trimesh.load(scene_dir / entry["mesh"], force="mesh", process=False)
        object_frame = np.asarray(loaded.vertices) @ np.linalg.inv(GLTF_FROM_OBJECT)[:3, :3].T
        pose = np.asarray(entry["pose"])
        arrays[entry["id"]] = object_frame @ pose[:3, :3].T + pose[:3, 3]
    np.savez(out, **arrays)


def tracked_room(out: Path) -> None:
    import shutil

    from backend.capture import read_capture
    from backend.capture.types import CaptureConfig
    from backend.eval.synth import generate_scene

    room = generate_scene("cluttered", 3, out / "room", 192, 144, 40, textured=True)
    truth = read_capture(room, CaptureConfig(max_frames=0))
    (out / "plate").mkdir()
    for i in range(len(truth.frames)):
        shutil.copy(room / "rgb" / f"{i:06d}.png", out / "plate" / f"{i + 1:04d}.png")
    rng = np.random.default_rng(0)
    K = truth.frames[0].K
    points = []
    for i in range(0, len(truth.frames), 4):  # points on the surfaces seen by every 4th frame
        f = truth.frames[i]
        v, u = np.nonzero(f.depth > 0)
        pick = rng.choice(len(u), 60, replace=False)
        z = f.depth[v[pick], u[pick]]
        cam = np.stack([(u[pick] - K[0, 2]) / K[0, 0] * z, (v[pick] - K[1, 2]) / K[1, 1] * z, z], 1)
        points.append(cam @ f.T_world_cam[:3, :3].T + f.T_world_cam[:3, 3])
    points = np.concatenate(points)
    observations = []
    for i, f in enumerate(truth.frames):
        inv = np.linalg.inv(f.T_world_cam)
        cam = points @ inv[:3, :3].T + inv[:3, 3]
        uv = (cam @ K.T)[:, :2] / np.maximum(cam[:, 2:], 1e-9)
        for j, ((uu, vv), z) in enumerate(zip(uv, cam[:, 2])):
            if z > 0.1 and 4 < uu < 187 and 4 < vv < 139:
                seen = f.depth[int(round(vv)), int(round(uu))]
                if seen > 0 and abs(seen - z) < 0.02 * z:  # not hidden behind something nearer
                    observations.append([j, i, float(uu), float(vv)])
    (out / "markers.json").write_text(json.dumps({"K": K.tolist(), "width": 192, "height": 144,
                                                  "points": points.tolist(), "observations": observations}))


def score_cameras(room: Path, scene: Path) -> None:
    from backend.capture import read_capture
    from backend.capture.types import CaptureConfig
    from backend.eval.rgb import pose_scores

    truth = read_capture(room, CaptureConfig(max_frames=0))
    meta = json.loads((scene / "scene.json").read_text())
    frames = meta["cameras"]["frames"]
    index = [int(f["source"].split(".")[0]) - 1 for f in frames]  # plate/0001.png is room frame 0
    scores = pose_scores([np.array(f["T_world_cam"]) for f in frames], [truth.frames[i].T_world_cam for i in index])
    print(json.dumps({**scores, "frames": len(frames), "estimated": meta["capture"].get("estimated")}))


def main() -> int:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("make-scene")
    p.add_argument("out", type=Path)
    p.add_argument("--objects", type=int, default=6)
    p.add_argument("--texture", type=int, default=64)
    p.add_argument("--detailed", action="store_true", help="20k-face objects (import benchmark)")
    p = sub.add_parser("make-exported-scene")
    p.add_argument("out", type=Path)
    p.add_argument("--objects", type=int, default=6)
    p.add_argument("--texture", type=int, default=64)
    p = sub.add_parser("make-tucked-scene")
    p.add_argument("out", type=Path)
    p.add_argument("--hulls-only", action="store_true")
    p = sub.add_parser("world-vertices")
    p.add_argument("scene", type=Path)
    p.add_argument("out", type=Path)
    p = sub.add_parser("tracked-room")
    p.add_argument("out", type=Path)
    p = sub.add_parser("score-cameras")
    p.add_argument("room", type=Path)
    p.add_argument("scene", type=Path)
    args = parser.parse_args()
    if args.command == "make-scene":
        make_scene(args.out, args.objects, args.texture, args.detailed)
    elif args.command == "make-exported-scene":
        return make_exported_scene(args.out, args.objects, args.texture)
    elif args.command == "make-tucked-scene":
        make_tucked_scene(args.out, args.hulls_only)
    elif args.command == "tracked-room":
        tracked_room(args.out)
    elif args.command == "score-cameras":
        score_cameras(args.room, args.scene)
    else:
        world_vertices(args.scene, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
