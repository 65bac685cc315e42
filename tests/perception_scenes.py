"""Small ray-cast rooms for perception tests: boxes and tables in a walled room, posed RGB-D frames.

Kept apart from the benchmark generator so the tests pin down exact layouts (touching boxes, a
table with items) with a few frames at low resolution.
"""

import numpy as np

from backend.box_iou import box_iou_3d
from backend.capture.types import Capture, Frame
from backend.geometry import OBB, look_at
from backend.perception.boxes import fit_yaw_box


def box_mesh(center, extents, yaw=0.0):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(*extents)
    mesh.translate(-np.asarray(extents) / 2)
    c, s = np.cos(yaw), np.sin(yaw)
    mesh.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), center=(0, 0, 0))
    mesh.translate(center)
    return mesh


def table_meshes(center_xy, size, height, yaw=0.0, top=0.04, leg=0.05):
    """A table: top slab plus four legs inset by a leg width (one object)."""
    cx, cy = center_xy
    c, s = np.cos(yaw), np.sin(yaw)
    parts = [box_mesh([cx, cy, height - top / 2], [size[0], size[1], top], yaw)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            lx, ly = sx * (size[0] / 2 - 1.5 * leg), sy * (size[1] / 2 - 1.5 * leg)
            parts.append(box_mesh([cx + c * lx - s * ly, cy + s * lx + c * ly, (height - top) / 2],
                                  [leg, leg, height - top], yaw))
    return parts



def render_room(objects, n_frames=8, width=160, height=120, room=(4.0, 3.5, 2.6), noise=0.0, seed=0,
                with_walls=True):
    """Ray-cast a room holding ``objects`` (list of (list of meshes, rgb 0-1)).

    Returns the capture and the ground-truth boxes of the objects (a yaw box around each
    object's meshes).
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    colours = []
    rx, ry, rz = room
    structure = [box_mesh([0, 0, -0.05], [rx, ry, 0.1])]
    if with_walls:
        structure += [box_mesh([0, 0, rz + 0.05], [rx, ry, 0.1]),
                      box_mesh([rx / 2 + 0.05, 0, rz / 2], [0.1, ry, rz]),
                      box_mesh([-rx / 2 - 0.05, 0, rz / 2], [0.1, ry, rz]),
                      box_mesh([0, ry / 2 + 0.05, rz / 2], [rx, 0.1, rz]),
                      box_mesh([0, -ry / 2 - 0.05, rz / 2], [rx, 0.1, rz])]
    owner = []
    for k, m in enumerate(structure):
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        colours.append([0.75, 0.72, 0.68] if k else [0.45, 0.35, 0.3])
        owner.append(-1)
    gt = []
    for k, (meshes, rgb) in enumerate(objects):
        allv = []
        for m in meshes:
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
            colours.append(rgb)
            owner.append(k)
            allv.append(np.asarray(m.vertices))
        v = np.concatenate(allv)
        gt.append(fit_yaw_box(v, trim=0.0))
    colours, owner = np.array(colours), np.array(owner)
    f = 0.8 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    frames = []
    for i in range(n_frames):
        a = 2 * np.pi * i / max(n_frames, 1) + 0.3
        eye = [0.42 * rx * np.cos(a), 0.42 * ry * np.sin(a), 1.6]
        target = [-0.1 * rx * np.cos(a), -0.1 * ry * np.sin(a), 0.5]
        T = look_at(eye, target)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T)), width, height)
        hit = scene.cast_rays(rays)
        t = hit["t_hit"].numpy()
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        dirs = rays.numpy()[..., 3:]
        depth = (t * (dirs @ T[:3, 2])).astype(np.float32)
        ok = np.isfinite(depth)
        gid = np.where(ok, gid, 0)
        shade = 0.75 + 0.25 * np.abs(hit["primitive_normals"].numpy() @ np.array([0.3, 0.5, 0.8]))
        rgb = np.clip(colours[gid] * shade[..., None] * 255, 0, 255).astype(np.uint8)
        depth = np.where(ok, depth, 0)
        if noise:
            depth = np.where(ok, depth * (1 + noise * rng.standard_normal(depth.shape)), 0).astype(np.float32)
        frames.append(Frame(rgb=rgb, depth=depth, K=K, T_world_cam=T, name=f"frame {i}"))
    return Capture(frames=frames, up=np.array([0, 0, 1.0]), source="synthetic room"), gt


def iou_best(pred: list[OBB], gt: OBB) -> float:
    """The best 3D IoU of ``gt`` with any of ``pred``."""
    return max((box_iou_3d(p, gt) for p in pred), default=0.0)


def model_meshes(model, center_xy=(0.0, 0.0), yaw=0.0):
    """A benchmark furniture model (backend.eval.synth.furniture) as Open3D meshes standing at ``center_xy``."""
    import open3d as o3d

    from backend.eval.synth.furniture import centered

    out = []
    for part in centered(model).parts:
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(part.vertices),
                                         o3d.utility.Vector3iVector(part.faces))
        c, s = np.cos(yaw), np.sin(yaw)
        mesh.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), center=(0, 0, 0))
        mesh.translate([center_xy[0], center_xy[1], 0.0])
        out.append(mesh)
    return out


def box_surface(lo, hi, faces="+x -x +y -y +z -z", step=0.02):
    """Points every ``step`` on the named faces ("+x -y +z ...", default all six) of the box
    ``lo``–``hi``, face by face in that order, with outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    points, normals = [], []
    for face in faces.split():
        side, axis = (1 if face[0] == "+" else -1), "xyz".index(face[1])
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(np.arange(lo[u], hi[u] + 1e-9, step), np.arange(lo[v], hi[v] + 1e-9, step))
        grid = np.zeros((gu.size, 3))
        grid[:, u], grid[:, v], grid[:, axis] = gu.ravel(), gv.ravel(), hi[axis] if side > 0 else lo[axis]
        normal = np.zeros(3)
        normal[axis] = side
        points.append(grid)
        normals.append(np.tile(normal, (len(grid), 1)))
    return np.concatenate(points), np.concatenate(normals)
