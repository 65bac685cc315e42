"""Planar priors: depth for the textureless parts of walls and floors, from the planes around them.

Stereo leaves blank walls empty (no window there is distinctive). The depth that stereo did find
is fused, the large planes in it are extracted (RANSAC), and each empty, textureless pixel whose
viewing ray meets such a plane where the plane was seen (a dilated occupancy grid of its inliers)
and whose colour matches the plane's is given that plane's depth. A textureless object in front
of a wall differs from it in colour, so it stays empty rather than being flattened onto the wall.
"""

from dataclasses import dataclass, replace

import cv2
import numpy as np

from backend.capture.observations import fuse_point_cloud

VOXEL = 0.04
"""Working-scale metres: the fused cloud the planes are fitted to."""
PLANE_DISTANCE = 0.03
"""RANSAC inlier distance to a plane."""
MIN_PLANE_SHARE = 0.06
"""A plane holds at least this share of the fused points."""
MAX_PLANES = 6
CELL = 0.15
"""Occupancy grid cell of a plane's inliers; empty pixels are filled within 2 cells of one."""
MAX_TEXTURE = 3.0
"""Only pixels whose 5×5 neighbourhood varies less than this (grey levels, std) are filled."""
MAX_COLOUR_DIFFERENCE = 0.08
"""Mean absolute RGB difference (0-1) between a filled pixel and its plane's median colour."""


@dataclass
class _Plane:
    normal: np.ndarray
    offset: float
    basis: np.ndarray
    """(2, 3) in-plane axes."""
    origin: np.ndarray
    occupied: np.ndarray
    """(H, W) bool grid over the plane's inlier extent (dilated)."""
    lo: np.ndarray
    colour: np.ndarray


def find_planes(points: np.ndarray, colours: np.ndarray) -> list[_Plane]:
    import open3d as o3d

    planes: list[_Plane] = []
    remaining = np.arange(len(points))
    min_points = max(50, int(MIN_PLANE_SHARE * len(points)))
    for k in range(MAX_PLANES):
        if len(remaining) < min_points:
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[remaining]))
        o3d.utility.random.seed(k)
        model, inliers = pcd.segment_plane(PLANE_DISTANCE, 3, 300)
        inliers = np.asarray(inliers)
        if len(inliers) < min_points:
            break
        idx = remaining[inliers]
        remaining = np.delete(remaining, inliers)
        normal = np.asarray(model[:3], dtype=np.float64)
        norm = np.linalg.norm(normal)
        normal, offset = normal / norm, -float(model[3]) / norm
        helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u)
        basis = np.stack([u, np.cross(normal, u)])
        origin = normal * offset
        uv = (points[idx] - origin) @ basis.T
        lo = uv.min(0) - 2 * CELL
        cells = np.floor((uv - lo) / CELL).astype(int)
        shape = cells.max(0) + 3
        grid = np.zeros(shape, np.uint8)
        grid[cells[:, 0], cells[:, 1]] = 1
        grid = cv2.dilate(grid, np.ones((5, 5), np.uint8)).astype(bool)
        planes.append(_Plane(normal, offset, basis, origin, grid, lo, np.median(colours[idx], axis=0)))
    return planes


def fill_frame(frame, planes: list[_Plane]) -> np.ndarray:
    """The frame's depth with its textureless empty pixels filled from ``planes``."""
    depth = frame.depth.copy()
    grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.blur(grey, (5, 5))
    std = np.sqrt(np.maximum(cv2.blur(grey * grey, (5, 5)) - mean * mean, 0))
    todo = (depth <= 0) & (std < MAX_TEXTURE)
    v, u = np.nonzero(todo)
    if not len(v):
        return depth
    rays = np.linalg.inv(frame.K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    R, c = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
    world_rays = (R @ rays).T
    colours = frame.rgb[v, u].astype(np.float64) / 255.0
    best = np.full(len(v), np.inf)
    for plane in planes:
        denom = world_rays @ plane.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (plane.offset - c @ plane.normal) / denom
        ok = np.isfinite(z) & (z > 0) & (z < best)
        hit = c + world_rays * z[:, None]
        cells = np.floor(((hit - plane.origin) @ plane.basis.T - plane.lo) / CELL).astype(int)
        inside = ok & np.all(cells >= 0, axis=1) & (cells[:, 0] < plane.occupied.shape[0]) & (
            cells[:, 1] < plane.occupied.shape[1])
        inside[inside] = plane.occupied[cells[inside, 0], cells[inside, 1]]
        match = inside & (np.abs(colours - plane.colour).mean(1) < MAX_COLOUR_DIFFERENCE)
        best[match] = z[match]
    filled = np.isfinite(best)
    depth[v[filled], u[filled]] = best[filled].astype(np.float32)
    return depth


def fill_planes(capture):
    """A copy of ``capture`` (posed, with estimated depth) with planar fill on every frame."""
    cloud = fuse_point_cloud(capture, voxel_size=VOXEL, stride=2)
    if len(cloud.points) < 100:
        return capture
    planes = find_planes(cloud.points, cloud.colors)
    if not planes:
        return capture
    return replace(capture, frames=[replace(f, depth=fill_frame(f, planes)) for f in capture.frames])
