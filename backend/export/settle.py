"""Settle pass: make a reconstructed scene simulation-ready before it is written.

Reconstructed poses are off by millimetres to centimetres: objects hover above the floor,
sink into it, or overlap their neighbours, and a rigid-body solver turns that into jumps
and slides. The pass moves objects by translations only, as little as it can:

1. drop: bottom-up, each object is lowered (or raised) so that it rests on the highest
   surface below it — the background (floor) or an object already placed — found by casting
   rays straight down from the object's mid-height through its surface points (a surface that would
   lift it by more than a quarter of its height is a sideways overlap, not a support);
2. separate: objects that still interpenetrate another object or the background by more
   than the tolerance are pushed apart horizontally, the smaller one moving, along the
   direction that takes its penetrating surface points out;

and repeats while the second step moved something (a pushed object may need a new support).

Objects are assumed watertight (signed distance uses inside/outside). The background may be
open; its faces must face the free space of the room (the side the cameras saw).
"""

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh

from backend.geometry import transform_points
from backend.meshing.types import ObjectAsset

SURFACE_SAMPLES = 1500
"""Surface points per object used to measure penetration (plus its vertices)."""
MAX_RAYS = 2000
"""Surface points per object cast down to find its support."""
MAX_SINK_M = 0.05
MAX_SINK_FRACTION = 0.25
"""An object is raised onto a surface only if that lifts it by at most max(MAX_SINK_M,
MAX_SINK_FRACTION × its height); anything higher is an overlap for the separate step."""


@dataclass
class _Body:
    id: str
    vertices: np.ndarray
    """(V, 3) world-space vertices at the reconstructed pose (welded); ``offset`` moves them."""
    faces: np.ndarray
    samples: np.ndarray
    """(N, 3) world-space surface points (vertices and area-uniform samples) at the reconstructed pose."""
    volume: float
    offset: np.ndarray
    _scene: o3d.t.geometry.RaycastingScene | None = field(default=None, repr=False)
    _bounds: np.ndarray | None = field(default=None, repr=False)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) world-space box (min, max) at the current offset."""
        if self._bounds is None:
            self._bounds = np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])
        return self._bounds + self.offset

    @property
    def scene(self) -> o3d.t.geometry.RaycastingScene:
        """Ray-casting scene of the body at its reconstructed pose, built once: the body only
        translates, so queries move by −offset instead of rebuilding it."""
        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                      o3d.core.Tensor(self.faces.astype(np.uint32)))
        return self._scene


def _body(asset: ObjectAsset) -> _Body:
    mesh = trimesh.Trimesh(transform_points(asset.pose, asset.vertices.astype(np.float64)), asset.faces, process=True)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    samples, _ = trimesh.sample.sample_surface(mesh, SURFACE_SAMPLES, seed=0)
    return _Body(asset.id, np.asarray(mesh.vertices), np.asarray(mesh.faces), np.vstack([mesh.vertices, samples]),
                 float(abs(mesh.volume)), np.zeros(3))


def _tensor(points: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))


def _boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    return bool(np.all(a[0] < b[1] + margin) and np.all(b[0] < a[1] + margin))


def _drop(body: _Body, supports: list[_Body]) -> None:
    """Move ``body`` vertically so its lowest point over its supports touches the highest of them."""
    points = body.samples[np.linspace(0, len(body.samples) - 1, min(len(body.samples), MAX_RAYS)).astype(int)]
    points = points + body.offset
    lo, hi = body.bounds
    mid_z = 0.5 * (lo[2] + hi[2])
    rays = np.column_stack([points[:, :2], np.full(len(points), mid_z), np.tile([0.0, 0.0, -1.0], (len(points), 1))])
    t_hit = np.full(len(points), np.inf)
    for support in supports:
        s_lo, s_hi = support.bounds
        # every ray starts inside the body's footprint at mid-height and goes down
        if np.any(s_lo[:2] > hi[:2] + 1e-6) or np.any(s_hi[:2] < lo[:2] - 1e-6) or s_lo[2] > mid_z:
            continue
        shifted = rays.copy()
        shifted[:, :3] -= support.offset
        t_hit = np.minimum(t_hit, support.scene.cast_rays(_tensor(shifted))["t_hit"].numpy().astype(np.float64))
    hit = np.isfinite(t_hit)
    rise = (mid_z - t_hit[hit]) - points[hit, 2]
    # a surface far above the object's bottom is a neighbour it overlaps sideways, not its support
    height = hi[2] - lo[2]
    rise = rise[rise <= max(MAX_SINK_M, MAX_SINK_FRACTION * height)]
    if len(rise):
        body.offset[2] += float(rise.max())


def _push_out_of_object(points: np.ndarray, other: _Body, tolerance: float) -> np.ndarray | None:
    """Horizontal move taking ``points`` out of the closed mesh ``other``; None when within tolerance."""
    local = points - other.offset
    depth = -other.scene.compute_signed_distance(_tensor(local)).numpy().astype(np.float64)  # positive inside
    inside = depth > tolerance
    if not np.any(inside):
        return None
    closest = other.scene.compute_closest_points(_tensor(local[inside]))["points"].numpy().astype(np.float64)
    return _horizontal_push(closest - local[inside], float(depth[inside].max()))


def _push_out_of_background(points: np.ndarray, background: o3d.t.geometry.RaycastingScene,
                            tolerance: float) -> np.ndarray | None:
    """Horizontal move taking ``points`` back to the free side of the background's faces."""
    found = background.compute_closest_points(_tensor(points))
    closest = found["points"].numpy().astype(np.float64)
    normals = found["primitive_normals"].numpy().astype(np.float64)
    distance = np.linalg.norm(points - closest, axis=1)
    behind = (np.einsum("ij,ij->i", points - closest, normals) < 0) & (distance > tolerance)
    if not np.any(behind):
        return None
    return _horizontal_push(normals[behind] * distance[behind, None], float(distance[behind].max()))


def _horizontal_push(directions: np.ndarray, depth: float) -> np.ndarray | None:
    push = directions.sum(axis=0)
    push[2] = 0.0
    length = np.linalg.norm(push)
    if length < 1e-9:
        return None  # a purely vertical overlap: the drop step owns those
    return push / length * (depth + 5e-4)


def _separate(bodies: list[_Body], background: _Body, tolerance: float) -> bool:
    """One sweep of horizontal push-outs; True when anything moved."""
    moved = False
    for i, body in enumerate(bodies):
        for other in [background, *bodies[i + 1:]]:
            if not _boxes_overlap(body.bounds, other.bounds, tolerance):
                continue
            if other is background:
                mover = body
                push = _push_out_of_background(body.samples + body.offset, background.scene, tolerance)
            else:
                # the smaller object moves: it is the one a person would nudge
                mover, fixed = (body, other) if body.volume <= other.volume else (other, body)
                lo, hi = fixed.bounds
                points = mover.samples + mover.offset
                points = points[np.all((points > lo - tolerance) & (points < hi + tolerance), axis=1)]
                push = _push_out_of_object(points, fixed, tolerance) if len(points) else None
            if push is not None:
                mover.offset += push
                moved = True
    return moved


def settle_offsets(assets: list[ObjectAsset], tolerance_m: float = 0.005, rounds: int = 4) -> dict[str, np.ndarray]:
    """World translation per asset id that puts every object on its support without overlaps
    beyond ``tolerance_m``; the background's is always zero."""
    background = _body(next(a for a in assets if a.kind == "background"))
    bodies = [_body(a) for a in assets if a.kind != "background"]

    def drop_all():
        placed = [background]
        for body in sorted(bodies, key=lambda b: b.bounds[0, 2]):
            _drop(body, placed)
            placed.append(body)

    for _ in range(rounds):
        drop_all()
        if not _separate(bodies, background, tolerance_m):
            break
    else:
        drop_all()
    offsets = {b.id: b.offset.copy() for b in bodies}
    offsets[background.id] = np.zeros(3)
    return offsets
