"""A real scan with labels: posed RGB-D loops rendered from the Replica office0 mesh.

The mesh (``replica_office0_3dmatch/replica/office0_mesh.ply`` in the shared data folder) is a
real reconstruction of an office; its objects were labelled once by hand in
``annotations/replica_office0.json`` (ids, categories, yaw boxes, and a face-membership rule).
Here the mesh is ray-cast along two camera loops (60 frames each by default) into benchmark
captures with a ``gt/`` folder, scored like the synthetic tiers. Nothing of the mesh enters the
repository; without the shared data the benchmark and its tests skip.
"""

import json
from pathlib import Path

import numpy as np

from backend.geometry import OBB, look_at

ANNOTATION = Path(__file__).with_name("annotations") / "replica_office0.json"
LOOPS = ((0.55, 1.35), (0.35, 1.6))
"""Camera loops: (radius as a share of the room's half size, eye height above the floor in m)."""


def default_mesh() -> Path:
    from backend.eval.synth.scene import DEFAULT_MESH_ROOT

    return DEFAULT_MESH_ROOT.parent / json.loads(ANNOTATION.read_text())["mesh"]


def load_labels(mesh_path: Path):
    """The mesh, the annotation, and per face the index of its object (−1 = background)."""
    import trimesh

    labels = json.loads(ANNOTATION.read_text())
    mesh = trimesh.load(mesh_path, process=False)
    centroids = mesh.triangles_center
    rule = labels["membership"]
    owner = np.full(len(mesh.faces), -1)
    above = centroids[:, 2] > labels["floor_z"] + rule["floor_band_m"]
    for k, obj in enumerate(labels["objects"]):
        inside = OBB.from_json(obj["obb"]).contains(centroids, margin=rule["margin_m"]) & above & (owner < 0)
        owner[inside] = k
    return mesh, labels, owner


def replica_captures(mesh_path: str | Path | None, cache_dir: Path, width: int = 320, height: int = 240,
                     n_frames: int = 60) -> list[Path]:
    """Benchmark captures of the labelled office (one per loop), rendered into ``cache_dir`` once."""
    from backend.errors import Fire3DError

    mesh_path = Path(mesh_path) if mesh_path else default_mesh()
    if not mesh_path.is_file():
        raise Fire3DError(f"{mesh_path} is missing: pass --replica PATH/office0_mesh.ply, or put the shared "
                          "data folder next to the project (or set FIRE3D_SHARED_DATA).")
    out = []
    for k, loop in enumerate(LOOPS):
        path = Path(cache_dir) / f"replica_office0_loop{k}_{width}x{height}_f{n_frames}"
        if not (path / "capture.json").is_file():
            render_capture(mesh_path, path, loop, width, height, n_frames)
        out.append(path)
    return out


def render_capture(mesh_path: Path, out_dir: Path, loop: tuple[float, float], width: int, height: int,
                   n_frames: int) -> Path:
    """Ray-cast one loop around the office into a capture folder with ground truth."""
    import open3d as o3d
    import trimesh

    from backend.capture.ground_truth import write_ground_truth
    from backend.capture.types import Capture, Frame
    from backend.capture.writer import write_capture
    from backend.eval.synth.cameras import intrinsics
    from backend.eval.synth.render_raycast import _to_tensor_mesh, pixel_rays
    from backend.output import output_folder

    mesh, labels, owner = load_labels(mesh_path)
    floor = labels["floor_z"]
    faces = np.asarray(mesh.faces)
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64) / 255
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(_to_tensor_mesh(np.asarray(mesh.vertices), faces))
    objects = [OBB.from_json(o["obb"]) for o in labels["objects"]]
    centre = np.median(np.asarray(mesh.vertices)[:, :2], axis=0)
    half = (np.quantile(mesh.vertices[:, :2], 0.98, axis=0) - np.quantile(mesh.vertices[:, :2], 0.02, axis=0)) / 2
    K = intrinsics(width, height, 65.0)
    rng = np.random.default_rng(len(out_dir.name))
    frames, instance_images, seen = [], [], np.zeros(len(objects), int)
    value_of = np.r_[owner + 2, 1][np.where(owner < 0, len(owner), np.arange(len(owner)))]  # object k → k + 2
    for i in range(n_frames):
        a = 2 * np.pi * i / n_frames
        eye = np.r_[centre + loop[0] * half * [np.cos(a), np.sin(a)], floor + loop[1]]
        target = np.r_[centre - 0.3 * half * [np.cos(a), np.sin(a)], floor + 0.5]
        T = look_at(eye, target + rng.normal(0, 0.05, 3), np.radians(rng.normal(0, 2)))
        origins, dirs = pixel_rays(K, T, width, height)
        hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([origins, dirs], axis=1).astype(np.float32)))
        t = hit["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(t)
        prim = np.where(ok, hit["primitive_ids"].numpy().astype(np.int64), 0)
        uv = hit["primitive_uvs"].numpy().astype(np.float64)
        rgb = np.einsum("nk,nkc->nc", np.c_[1 - uv.sum(axis=1), uv], colours[faces[prim]])
        instances = np.where(ok, value_of[prim], 0).astype(np.uint16).reshape(height, width)
        seen += np.bincount(instances.ravel(), minlength=len(objects) + 2)[2:] >= 10
        rgb = (np.clip(np.where(ok[:, None], rgb, 0), 0, 1) * 255).round().astype(np.uint8)
        depth = np.where(ok, t, 0).astype(np.float32)
        frames.append(Frame(rgb=rgb.reshape(height, width, 3), depth=depth.reshape(height, width),
                            K=K.copy(), T_world_cam=T, name=f"replica frame {i}"))
        instance_images.append(instances)
    gt_objects, meshes = [], {}
    for k, obj in enumerate(labels["objects"]):
        rel = f"gt/meshes/{obj['id']}.ply"
        meshes[rel] = trimesh.Trimesh(mesh.vertices, faces[owner == k], process=True)
        gt_objects.append({"id": obj["id"], "instance_value": k + 2, "category": obj["category"], "obb": obj["obb"],
                           "mesh": rel, "frames_visible": int(seen[k])})
    meshes["gt/background.ply"] = trimesh.Trimesh(mesh.vertices, faces[owner < 0], process=True)
    # A rendered capture replaces an earlier one at out_dir (never a folder of anything else).
    with output_folder(out_dir, "capture", overwrite=True) as folder:
        write_ground_truth(folder / "gt", gt_objects, meshes, instance_images,
                           {"source": "replica office0 (hand-labelled)", "loop": list(loop),
                            "background": {"instance_value": 1, "mesh": "gt/background.ply"}})
        write_capture(Capture(frames=frames, up=np.array([0.0, 0.0, 1.0]), depth_scale=1000.0,
                              source="replica:office0", source_format="fire3d-replica"), folder)
    return out_dir
