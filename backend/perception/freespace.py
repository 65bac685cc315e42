"""Observed free space: where the depth frames saw through, and boxes grown into what no frame saw.

A camera that sees a surface at depth d has seen the space in front of it empty. A bag seen from
the front only (its back to a wall) leaves points on its front; the box around them is as deep as
that skin, half the bag's depth on the benchmark's dev split. Its back lies in space no frame saw
through, so the box may grow there; where a frame saw through (its sides seen from around it),
where other surfaces or a wall stand, or where its own surface shows where it ends (a box's lid),
it does not.
"""

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from backend.capture.observations import DepthMargin, count_visibility
from backend.geometry import OBB


class FreeSpace:
    """A capture's depth frames at a pixel stride (every ``stride``-th row and column, intrinsics
    scaled to match): enough to tell where a frame saw through, at a quarter of the pixels."""

    def __init__(self, capture, stride: int = 2):
        scale = np.diag([1.0 / stride, 1.0 / stride, 1.0])
        frames = [replace(f, depth=np.ascontiguousarray(f.depth[::stride, ::stride], np.float32), K=scale @ f.K)
                  for f in capture.frames]
        self.capture = replace(capture, frames=frames)

    def seen_through(self, points: np.ndarray, margin: float) -> np.ndarray:
        """Per point: how many frames saw a surface more than ``margin`` behind it along their ray
        (it is observed empty there): the free count of visibility carving."""
        points = np.asarray(points, np.float32).reshape(-1, 3)
        return count_visibility(self.capture, points, DepthMargin(base=margin, per_m2=0.0)).free


def seen_under(boxes: list[OBB], floor_z: float, free: FreeSpace, margin: float) -> np.ndarray:
    """Per box: the fraction of the space between the floor and the box's bottom, under its
    footprint, that some frame saw through (one visibility count for all boxes)."""
    grid = np.linspace(-0.4, 0.4, 5)
    x, y, z = (c.ravel() for c in np.meshgrid(grid, grid, np.linspace(0.1, 0.9, 5)))
    samples = []
    for box in boxes:
        bottom = box.center[2] - box.extents[2] / 2
        below = box.center + np.c_[x * box.extents[0], y * box.extents[1], np.zeros(x.size)] @ box.rotation.T
        below[:, 2] = floor_z + z * (bottom - floor_z)
        samples.append(below)
    if not samples:
        return np.zeros(0)
    seen = free.seen_through(np.concatenate(samples), margin) > 0
    return seen.reshape(len(boxes), x.size).mean(axis=1)


def _face_seen(box: OBB, local: np.ndarray, normals: np.ndarray, axis: int, side: int, voxel: float) -> bool:
    """True when the object's own points close its ``side`` face along ``axis``: its seen surface is
    not a skin facing away from the face (a bag seen from the front has 75-100 % of its points
    facing forward; a table, a sofa or a desk seen from one side, at most half), outward-facing
    surface covers the face (a box's back seen by some frame), or its top reaches the face's edge
    all along it (a box's lid seen from above; a bag's rounded top reaches only part of it)."""
    other = 1 - axis
    if np.mean(side * normals @ box.rotation[:, axis] < -0.3) < 0.7:
        return True
    near = np.abs(local[:, axis] - side * box.extents[axis] / 2) < 2 * voxel
    outward = near & (side * normals @ box.rotation[:, axis] > 0.5)
    if np.count_nonzero(outward) * voxel * voxel > 0.3 * box.extents[other] * box.extents[2]:
        return True
    up = near & (normals[:, 2] > 0.7)
    return bool(up.any() and np.ptp(local[up, other]) > 0.9 * box.extents[other])


def grow_into_unseen(box: OBB, points: np.ndarray, normals: np.ndarray, free: FreeSpace, cloud: np.ndarray,
                     own: np.ndarray, walls: np.ndarray, step: float, margin: float, max_growth: float = 1.0) -> OBB:
    """``box`` around ``points`` (with ``normals``) grown along its horizontal axes, through each
    face that no own surface covers, in slabs of ``step`` that no frame saw through (by more than
    ``margin``) and that hold no surface of another object (``cloud``: every point of the cloud,
    ``own``: per point, whether it is this object's) and lie inside the ``walls`` ((W, 4) planes,
    normals into the room; the wall behind an object is as unseen as its back); by at most
    ``max_growth`` × its extent per axis and never wider than its longer side."""
    extents = box.extents.copy()
    local_points = box.to_local(points)
    open_faces = [(axis, side) for axis in (0, 1) for side in (1, -1)
                  if not _face_seen(box, local_points, normals, axis, side, step)]
    if not open_faces:
        return box
    reach = OBB(box.center, box.rotation, extents * np.r_[1 + 2 * max_growth, 1 + 2 * max_growth, 1])
    others = cloud[reach.contains(cloud, margin=step) & ~own]  # surfaces the box could grow into
    others = cKDTree(others) if len(others) else None
    lo, hi = -extents / 2, extents / 2
    long_side = float(extents[:2].max())
    grid = np.linspace(-0.25, 0.25, 5)
    s, zz = (c.ravel() for c in np.meshgrid(grid, np.linspace(-0.3, 0.3, 4)))
    for axis, side in open_faces:
        other = 1 - axis
        limit = min(max_growth * extents[axis], max(long_side - extents[axis], 0.0))
        grown = (hi[axis] - lo[axis]) - extents[axis]  # by the axis' other face already
        steps = int(np.floor((limit - grown) / step + 1e-9))
        if steps == 0:
            continue
        # Every slab this face could grow into, in one visibility count: slab i lies i + 1 steps out.
        face = hi[axis] if side > 0 else lo[axis]
        local = np.zeros((steps, s.size, 3))
        local[..., axis] = face + side * step * np.arange(1, steps + 1)[:, None]
        local[..., other] = (lo[other] + hi[other]) / 2 + s * (hi[other] - lo[other])
        local[..., 2] = (lo[2] + hi[2]) / 2 + zz * (hi[2] - lo[2])
        slabs = box.center + local @ box.rotation.T
        seen = (free.seen_through(slabs.reshape(-1, 3), margin) > 0).reshape(steps, s.size).mean(axis=1)
        for world, seen_through in zip(slabs, seen):
            if len(walls) and np.any(world @ walls[:, :3].T + walls[:, 3] < step):
                break  # a wall
            if seen_through > 0.5:
                break  # a frame saw through there: the object ends at this face
            if others is not None and others.query_ball_point(world, step / 2, p=np.inf, return_length=True).any():
                break  # another surface stands there
            if side > 0:
                hi[axis] += step
            else:
                lo[axis] -= step
    if np.allclose(lo, -extents / 2) and np.allclose(hi, extents / 2):
        return box
    return OBB.from_yaw(box.center + box.rotation @ ((lo + hi) / 2), box.yaw, hi - lo)
