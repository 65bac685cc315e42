"""The background as a closed room shell: floor slab, wall slabs and (when seen) a ceiling.

Structure behind objects is never observed, so the shell is built from the room's planes
rather than from its points: the floor at the height of the upward-facing background
points, walls at the robust extent of the background footprint (a minimum-area rectangle,
so the room's yaw is kept), the ceiling only where the capture saw one. Each slab is a
closed box and their union (manifold3d) is one watertight mesh, which is also the passive
collision shape.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from backend.geometry import OBB
from backend.perception.types import Instances


@dataclass
class RoomShell:
    obb: OBB
    """Gravity-aligned box of the room's interior (floor to ceiling / wall top)."""
    vertices: np.ndarray
    """(V, 3) float32 in the room's object frame (origin at the floor centre)."""
    faces: np.ndarray
    """(F, 3) int32, outward-facing (a closed solid)."""
    has_ceiling: bool


def _box(lo, hi) -> "object":
    import manifold3d

    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    return manifold3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


def estimate_room(instances: Instances, camera_positions: np.ndarray | None = None, thickness: float = 0.1,
                  ceiling_share: float = 0.02, camera_clearance: float = 0.3) -> RoomShell:
    """Room shell from the background instance's points (falls back to all points).

    The cameras stood inside the room, so the walls are pushed out to keep every camera position
    (``camera_positions``, (N, 3) world) at least ``camera_clearance`` inside: a capture that
    never looked behind itself does not get a wall right behind its cameras.
    """
    bg = instances.background
    idx = bg.point_indices if bg is not None and len(bg.point_indices) > 100 else np.arange(len(instances.points))
    pts = np.asarray(instances.points[idx], np.float64)
    nrm = np.asarray(instances.normals[idx], np.float64)

    up = nrm[:, 2] > 0.8
    low = pts[:, 2] < np.percentile(pts[:, 2], 30)
    floor_z = float(np.median(pts[up & low, 2])) if np.any(up & low) else float(np.percentile(pts[:, 2], 1))

    xy = pts[:, :2].astype(np.float32)
    (cx, cy), (w, h), angle = cv2.minAreaRect(np.ascontiguousarray(xy[:: max(1, len(xy) // 20000)]))
    yaw = np.deg2rad(angle)
    R2 = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    local = (pts[:, :2] - [cx, cy]) @ R2
    lo = np.percentile(local, 0.5, axis=0)
    hi = np.percentile(local, 99.5, axis=0)
    if camera_positions is not None and len(camera_positions):
        cams = (np.asarray(camera_positions)[:, :2] - [cx, cy]) @ R2
        lo = np.minimum(lo, cams.min(axis=0) - camera_clearance)
        hi = np.maximum(hi, cams.max(axis=0) + camera_clearance)
    centre_local = (lo + hi) / 2
    centre_xy = np.array([cx, cy]) + R2 @ centre_local
    size = hi - lo

    down = nrm[:, 2] < -0.8
    top_z = float(np.percentile(pts[:, 2], 99.5))
    has_ceiling = bool(np.mean(down & (pts[:, 2] > top_z - 0.15)) > ceiling_share)
    height = max(top_z - floor_z, 0.5)

    obb = OBB.from_yaw([centre_xy[0], centre_xy[1], floor_z + height / 2], yaw, [size[0], size[1], height])
    # Work in the room's object frame: +X along the longer side, origin at the floor centre.
    ex, ey, ez = obb.extents
    t = thickness
    parts = [
        _box([-ex / 2 - t, -ey / 2 - t, -t], [ex / 2 + t, ey / 2 + t, 0.0]),          # floor
        _box([-ex / 2 - t, -ey / 2 - t, -t], [-ex / 2, ey / 2 + t, ez]),              # walls
        _box([ex / 2, -ey / 2 - t, -t], [ex / 2 + t, ey / 2 + t, ez]),
        _box([-ex / 2 - t, -ey / 2 - t, -t], [ex / 2 + t, -ey / 2, ez]),
        _box([-ex / 2 - t, ey / 2, -t], [ex / 2 + t, ey / 2 + t, ez]),
    ]
    if has_ceiling:
        parts.append(_box([-ex / 2 - t, -ey / 2 - t, ez], [ex / 2 + t, ey / 2 + t, ez + t]))
    shell = parts[0]
    for p in parts[1:]:
        shell = shell + p
    mesh = shell.to_mesh()
    vertices = np.asarray(mesh.vert_properties, np.float32)[:, :3]
    faces = np.asarray(mesh.tri_verts, np.int32)
    return RoomShell(obb=obb, vertices=vertices, faces=faces, has_ceiling=has_ceiling)
