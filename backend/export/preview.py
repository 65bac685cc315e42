"""A quick look at a scene folder without Blender: ray-cast its textured meshes into a PNG.

The camera stands in a corner of the room, above head height, looking at the room's centre
(or takes an explicit pose). Each pixel shows the hit triangle's base-colour texel with a
little headlight shading so shapes read; objects get a thin outline against the background.
"""

from pathlib import Path

import cv2
import numpy as np

from backend.export.scene_writer import load_object_glb, read_scene
from backend.geometry import look_at, transform_points


def _capture_pose(capture: dict, boxes, room) -> np.ndarray | None:
    """Where a person stood: the capture camera that has the most objects in view, stepped back.

    Only the capture's text files are parsed (no images); its poses are levelled the way the
    scene was. None when the capture is gone or has no poses.
    """
    from backend.capture import readers
    from backend.capture.types import CaptureConfig
    from backend.errors import Fire3DError

    try:
        source = readers.parse(capture["path"], CaptureConfig())
    except (Fire3DError, OSError, KeyError):
        return None
    level = np.eye(4)
    level[:3, :3] = np.asarray(capture.get("leveling_rotation", np.eye(3)))
    level[:3, 3] = np.asarray(capture.get("leveling_translation", np.zeros(3)))
    poses = [level @ f.T_world_cam for f in source.frames if f.T_world_cam is not None and f.K is not None]
    if not poses or not boxes:
        return None
    centres = np.stack([b.center for b in boxes])

    def in_view(T):
        local = (centres - T[:3, 3]) @ T[:3, :3]
        z = local[:, 2]
        return np.sum((z > 0.3) & (np.abs(local[:, 0]) < 0.9 * z) & (np.abs(local[:, 1]) < 0.7 * z))

    best = max(poses, key=in_view)
    for step in (0.6, 0.3, 0.0):  # a step back shows more of the room, if the room has space behind
        T = best.copy()
        T[:3, 3] -= step * T[:3, 2]
        if room is None or room.contains(T[:3, 3][None], margin=-0.15)[0]:
            return T
    return best


def _overview_pose(room, boxes) -> np.ndarray:
    """Above head height in the room corner farthest from any object, looking at the room centre."""
    if room is None:
        return look_at(np.array([3.0, 3.0, 2.0]), np.zeros(3))
    floor = room.center[2] - room.extents[2] / 2
    target = np.r_[room.center[:2], floor + 0.5]
    best, best_clearance = None, -np.inf
    for corner in room.corners()[room.corners()[:, 2] < room.center[2]]:
        eye = np.r_[room.center[:2] + 0.75 * (corner[:2] - room.center[:2]), floor + min(2.0, 0.9 * room.extents[2])]
        clearance = min((np.linalg.norm(eye - b.center) - np.linalg.norm(b.extents) / 2 for b in boxes),
                        default=np.inf)
        if clearance > best_clearance:
            best, best_clearance = eye, clearance
    return look_at(best, target)


def render_preview(scene_dir: str | Path, out_png: str | Path, width: int = 800, height: int = 600,
                   T_world_cam: np.ndarray | None = None, fov_deg: float = 85.0) -> Path:
    import open3d as o3d

    scene_dir = Path(scene_dir)
    manifest = read_scene(scene_dir)
    rc = o3d.t.geometry.RaycastingScene()
    meshes = {}
    room = None
    for entry in manifest.objects:
        tm = load_object_glb(scene_dir / entry.mesh)
        pose = np.asarray(entry.pose)
        v = transform_points(pose, np.asarray(tm.vertices, np.float64)).astype(np.float32)
        gid = rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(np.asarray(tm.faces, np.uint32)))
        meshes[gid] = (tm, entry.kind)
        if entry.kind == "background":
            room = entry.obb
    if T_world_cam is None:
        boxes = [e.obb for e in manifest.objects if e.kind == "object"]
        T_world_cam = _capture_pose(manifest.capture, boxes, room)
        if T_world_cam is None:
            T_world_cam = _overview_pose(room, boxes)
    f = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T_world_cam)), width, height)
    hit = rc.cast_rays(rays)
    geom = hit["geometry_ids"].numpy()
    prim = hit["primitive_ids"].numpy()
    bary = hit["primitive_uvs"].numpy()
    normal = hit["primitive_normals"].numpy()
    ray_dir = rays.numpy()[..., 3:]
    image = np.full((height, width, 3), 40, np.uint8)
    for gid, (tm, _kind) in meshes.items():
        mask = geom == gid
        if not mask.any():
            continue
        col = tm.base_color_at(prim[mask], bary[mask]).astype(np.float32)
        d = ray_dir[mask] / np.linalg.norm(ray_dir[mask], axis=1, keepdims=True)
        shade = 0.55 + 0.45 * np.abs(np.einsum("ij,ij->i", normal[mask], d))
        image[mask] = np.clip(col * shade[:, None], 0, 255).astype(np.uint8)
    # Outline objects so separate instances are visible at a glance.
    objects = np.isin(geom, [g for g, (_, k) in meshes.items() if k == "object"])
    edges = cv2.morphologyEx((geom.astype(np.int64) % 65536).astype(np.uint16), cv2.MORPH_GRADIENT,
                             np.ones((3, 3), np.uint8)) > 0
    image[edges & cv2.dilate(objects.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)] = (255, 220, 60)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return out_png
