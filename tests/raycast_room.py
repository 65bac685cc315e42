"""A small box room rendered with exact depth by Open3D's RaycastingScene: test fixture only.

Floor top at z = 0 (+Z up), optional walls and ceiling, a few boxes on the floor, cameras
walking a circle at eye height and looking inward and down like a person with a phone.
"""

import numpy as np
import open3d as o3d

from backend.capture.types import Capture, Frame
from backend.geometry import look_at


def _box(min_corner, max_corner) -> o3d.geometry.TriangleMesh:
    size = np.subtract(max_corner, min_corner)
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(min_corner)
    return mesh


def room_boxes(walls: bool = True, ceiling: bool = False, floor: bool = True, objects: bool = True):
    """Axis-aligned boxes (min, max) of a 4 m × 5 m room with 2.5 m walls, in metres."""
    boxes = []
    if floor:
        boxes.append(((-2.0, -2.5, -0.1), (2.0, 2.5, 0.0)))
    if walls:
        boxes += [((-2.1, -2.6, -0.1), (-2.0, 2.6, 2.5)), ((2.0, -2.6, -0.1), (2.1, 2.6, 2.5)),
                  ((-2.1, -2.6, -0.1), (2.1, -2.5, 2.5)), ((-2.1, 2.5, -0.1), (2.1, 2.6, 2.5))]
    if ceiling:
        boxes.append(((-2.1, -2.6, 2.5), (2.1, 2.6, 2.6)))
    if objects:
        boxes += [((-0.9, -0.6, 0.0), (-0.3, 0.0, 0.5)), ((0.4, 0.3, 0.0), (1.0, 1.1, 0.8)),
                  ((-0.2, 0.8, 0.0), (0.2, 1.2, 0.3))]
    return boxes



def circle_poses(n_frames: int, radius: float = 1.3, height: float = 1.4, target_height: float = 0.4):
    angles = np.linspace(0, 2 * np.pi, n_frames, endpoint=False)
    return [look_at((radius * np.cos(a), radius * np.sin(a), height), (0.0, 0.0, target_height)) for a in angles]


class RaycastRoom:
    """The geometry plus a renderer of exact z-depth and flat per-box colours."""

    def __init__(self, boxes):
        self.boxes = boxes
        self.scene = o3d.t.geometry.RaycastingScene()
        for lo, hi in boxes:
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_box(lo, hi)))
        rng = np.random.default_rng(7)
        self.box_colors = rng.integers(40, 230, size=(len(boxes) + 1, 3)).astype(np.uint8)

    def render(self, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> Frame:
        uu, vv = np.meshgrid(np.arange(width), np.arange(height))
        # z = 1 in camera space, so the ray parameter at the hit is the z-depth.
        rays_cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(uu.shape)], -1)
        dirs = rays_cam @ T_world_cam[:3, :3].T
        origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], -1).astype(np.float32))
        hit = self.scene.cast_rays(rays)
        depth = hit["t_hit"].numpy()
        geometry = hit["geometry_ids"].numpy().astype(np.int64)
        valid = np.isfinite(depth)
        depth = np.where(valid, depth, 0.0).astype(np.float32)
        rgb = self.box_colors[np.where(valid, geometry, len(self.boxes))]
        return Frame(rgb=rgb, depth=depth, K=K.copy(), T_world_cam=T_world_cam.copy())

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from world points to the nearest box surface."""
        return self.scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


def intrinsics(width: int, height: int) -> np.ndarray:
    f = 0.8 * width
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def room_capture(poses, width: int = 160, height: int = 120, **room) -> tuple[Capture, RaycastRoom]:
    scene = RaycastRoom(room_boxes(**room))
    K = intrinsics(width, height)
    frames = [scene.render(T, K, width, height) for T in poses]
    for i, f in enumerate(frames):
        f.name = f"frame_{i}"
    return Capture(frames=frames, up=np.array([0.0, 0.0, 1.0]), source="raycast-room"), scene
