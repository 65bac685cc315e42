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
Each drop starts from the height the object was seen at, so rises never add up over rounds.

What it cannot fix it reports (``Settled.perched``): an object resting on another with its
centre of mass off what it touches would tip off it. The export then settles the *collision
shapes* (``rest_collision_shapes``, once the hulls and convex pieces are chosen): shallow
overlaps are pushed apart, deep ones and perched objects are glued with a fixed joint
(scene.json ``glued_to``), the honest outcome for a fragment perception cut from its object.

Objects are assumed watertight (signed distance uses inside/outside). The background may be
open; its faces must face the free space of the room (the side the cameras saw).
"""

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh

from backend.export.physics import welded_mesh
from backend.geometry import transform_points
from backend.meshing.types import ObjectAsset

SURFACE_SAMPLES = 1500
"""Surface points per object used to measure penetration (plus its vertices)."""
MAX_RAYS = 2000
"""Surface points per object cast down to find its support."""
CONTACT_M = 0.01
"""Points of an object within this of its support after the drop are where it touches it."""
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
    centre_of_mass: np.ndarray | None = None
    """World-space, at the reconstructed pose."""
    support: str | None = None
    """Id of what the drop step set it on (the background's id for the floor); None: nothing below."""
    contact: np.ndarray | None = None
    """(K, 2) world xy of its points that touch that support."""
    _scene: o3d.t.geometry.RaycastingScene | None = field(default=None, repr=False)
    _bounds: np.ndarray | None = field(default=None, repr=False)
    _drops: dict = field(default_factory=dict, repr=False)
    """Drop results by what they depend on (see ``_drop``): rounds repeat most drops unchanged."""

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


def _body(asset: ObjectAsset, mesh: trimesh.Trimesh | None = None) -> _Body:
    """The asset as a body at its pose; ``mesh``: its welded mesh (``welded_mesh``), when already made."""
    mesh = mesh if mesh is not None else welded_mesh(asset.vertices, asset.faces)
    samples, _ = trimesh.sample.sample_surface(mesh, SURFACE_SAMPLES, seed=0)
    centre = mesh.center_mass if mesh.is_watertight else mesh.convex_hull.center_mass
    vertices = transform_points(asset.pose, np.asarray(mesh.vertices))
    samples = np.vstack([vertices, transform_points(asset.pose, samples)])
    return _Body(asset.id, vertices, np.asarray(mesh.faces), samples, float(abs(mesh.volume)), np.zeros(3),
                 transform_points(asset.pose, np.asarray(centre)[None])[0])


def _tensor(points: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))


def _boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    return bool(np.all(a[0] < b[1] + margin) and np.all(b[0] < a[1] + margin))


def _drop(body: _Body, supports: list[_Body]) -> None:
    """Move ``body`` vertically so its lowest point over its supports (the background first)
    touches the highest of them.

    The height is found from the reconstructed one each time, never from an earlier round's: a
    rise accepted round after round would otherwise ratchet an object that overlaps a neighbour up
    onto it (a shelf's fragment ended 57 cm above where the cameras saw it, and fell)."""
    body.offset[2] = 0.0
    lo, hi = body.bounds
    mid_z = 0.5 * (lo[2] + hi[2])
    # every ray starts inside the body's footprint at mid-height and goes down
    below = [support for support in supports if not (
        np.any(support.bounds[0, :2] > hi[:2] + 1e-6) or np.any(support.bounds[1, :2] < lo[:2] - 1e-6)
        or support.bounds[0, 2] > mid_z)]
    # the outcome is a function of the body's horizontal place and where the supports under it stand
    key = (*body.offset[:2], *((id(s), *s.offset) for s in below))
    if key in body._drops:
        body.offset[2], body.support, body.contact = body._drops[key]
        return
    points = body.samples[np.linspace(0, len(body.samples) - 1, min(len(body.samples), MAX_RAYS)).astype(int)]
    points = points + body.offset
    rays = np.column_stack([points[:, :2], np.full(len(points), mid_z), np.tile([0.0, 0.0, -1.0], (len(points), 1))])
    t_hit = np.full(len(points), np.inf)
    hit_by = np.full(len(points), -1)
    for k, support in enumerate(below):
        shifted = rays.copy()
        shifted[:, :3] -= support.offset
        t = support.scene.cast_rays(_tensor(shifted))["t_hit"].numpy().astype(np.float64)
        hit_by[t < t_hit] = k
        t_hit = np.minimum(t_hit, t)
    rise = (mid_z - t_hit) - points[:, 2]
    # a surface far above the object's bottom is a neighbour it overlaps sideways, not its support
    height = hi[2] - lo[2]
    usable = np.isfinite(t_hit) & (rise <= max(MAX_SINK_M, MAX_SINK_FRACTION * height))
    body.support, body.contact = None, None
    if np.any(usable):
        body.offset[2] = float(rise[usable].max())
        touching = usable & (rise >= body.offset[2] - CONTACT_M)
        support = below[int(hit_by[np.flatnonzero(touching)[np.argmax(rise[touching])]])]
        body.support, body.contact = support.id, points[touching, :2]
        if body.offset[2] > 0 and support is not supports[0] and not _over_contact(
                body.centre_of_mass + body.offset, body.contact):
            # raised onto a neighbour's edge it overlaps (a cabinet onto the box beside it) and
            # tipping off it: that is no support; if the floor is just below, set it there and
            # leave the overlap to the separate step
            raised = body.offset[2], body.support, body.contact
            _drop(body, supports[:1])
            if body.support is None or abs(body.offset[2]) > MAX_SINK_M:
                body.offset[2], body.support, body.contact = raised
    body._drops[key] = body.offset[2], body.support, body.contact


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


def _separate(bodies: list[_Body], background: _Body, tolerance: float, pushes: dict) -> bool:
    """One sweep of horizontal push-outs; True when anything moved. ``pushes``: the push-outs worked
    out so far, by the two bodies and their offsets (most bodies stand where they stood last round)."""
    moved = False
    for i, body in enumerate(bodies):
        for other in [background, *bodies[i + 1:]]:
            if not _boxes_overlap(body.bounds, other.bounds, tolerance):
                continue
            # the smaller object moves: it is the one a person would nudge
            mover, fixed = (body, other) if other is background or body.volume <= other.volume else (other, body)
            key = (id(mover), id(fixed), *mover.offset, *fixed.offset)
            if key not in pushes:
                if fixed is background:
                    pushes[key] = _push_out_of_background(mover.samples + mover.offset, background.scene, tolerance)
                else:
                    lo, hi = fixed.bounds
                    points = mover.samples + mover.offset
                    points = points[np.all((points > lo - tolerance) & (points < hi + tolerance), axis=1)]
                    pushes[key] = _push_out_of_object(points, fixed, tolerance) if len(points) else None
            if pushes[key] is not None:
                mover.offset += pushes[key]
                moved = True
    return moved


@dataclass
class Settled:
    offsets: dict[str, np.ndarray]
    """World translation per asset id (the background's always zero)."""
    perched: list[tuple[str, str]]
    """(object id, id of the object it rests on) where it would tip off: its centre of mass is not
    over what it touches (a chair's back cut from its seat, standing on the seat's rear edge)."""
    supports: dict[str, str | None]
    """Per object id, the id of what it rests on (the background's id for the floor)."""


def settle_scene(assets: list[ObjectAsset], tolerance_m: float = 0.005, rounds: int = 4,
                 welded: dict[str, trimesh.Trimesh] | None = None) -> Settled:
    """Put every object on its support without overlaps beyond ``tolerance_m``; see the module's doc.
    ``welded``: the assets' welded meshes by id where already made (the physics plan's)."""
    welded = welded or {}
    background = _body(next(a for a in assets if a.kind == "background"))
    bodies = [_body(a, welded.get(a.id)) for a in assets if a.kind != "background"]

    def drop_all():
        placed = [background]
        for body in sorted(bodies, key=lambda b: b.bounds[0, 2]):
            _drop(body, placed)
            placed.append(body)

    pushes: dict = {}
    for _ in range(rounds):
        drop_all()
        if not _separate(bodies, background, tolerance_m, pushes):
            break
    else:
        drop_all()
    offsets = {b.id: b.offset.copy() for b in bodies}
    offsets[background.id] = np.zeros(3)
    perched = [(b.id, b.support) for b in bodies
               if b.support not in (None, background.id) and not _over_contact(b.centre_of_mass + b.offset, b.contact)]
    return Settled(offsets, perched, {b.id: b.support for b in bodies})


def _over_contact(centre: np.ndarray, contact: np.ndarray) -> bool:
    """Is the point's xy inside the convex polygon spanned by the contact points?"""
    from scipy.spatial import ConvexHull, QhullError

    try:
        polygon = ConvexHull(contact)
    except (QhullError, ValueError):  # fewer than three points, or all on a line: a knife edge
        return False
    return bool(np.all(polygon.equations[:, :2] @ centre[:2] + polygon.equations[:, 2] <= 1e-9))


SHAPE_TOLERANCE_M = 0.003
"""Overlap between two objects' collision shapes that is left alone: about what Blender's solver
absorbs without a visible jump (its margins are 1 mm)."""
MAX_SHAPE_PUSH_M = 0.01
"""Overlaps up to this deep are pushed apart (a resting contact a few millimetres off); deeper ones
are glued: two fragments of one object, or an item inside a shelf's convex piece, where a push
would carry an object visibly away from where it was seen."""
SHAPE_MARGIN_M = 0.001
"""pybullet's collision margin around each convex shape: the depth it reports for two overlapping shapes
is their overlap plus twice this (a box 8 mm into a hull comes back 10 mm deep)."""


@dataclass
class RestingShapes:
    offsets: dict[str, np.ndarray]
    """World translation per asset id, the settle pass's amended."""
    glued: list[tuple[str, str, float]]
    """(id, id, overlap in metres) of the pairs to hold together with a fixed joint."""


def rest_collision_shapes(assets: list[ObjectAsset], offsets: dict[str, np.ndarray],
                          shapes: dict[str, list[np.ndarray]], tolerance_m: float = SHAPE_TOLERANCE_M,
                          rounds: int = 6) -> RestingShapes:
    """Make the objects' *collision shapes* rest as the settle pass made their meshes rest.

    The settle pass separates the meshes, but a solver collides convex hulls or convex pieces,
    which reach further: a box beside a sofa's arm sits inside the arm's hull, a book inside the
    piece V-HACD made of a shelf's compartment, two fragments of one armchair inside each other.
    Bullet throws such pairs apart at the first frame (10-60 cm on the benchmark rooms). A pair that
    overlaps by at most ``MAX_SHAPE_PUSH_M`` is pushed apart along the contact normal, the smaller
    object moving (sideways rather than down into what holds it); a pair still overlapping by more
    than ``tolerance_m`` is glued. ``shapes``: per dynamic object id, its convex pieces
    (object-frame vertices; its hull when it has no pieces). Translations only, as in the settle pass.
    """
    from backend.export.collision import _pybullet

    pybullet = _pybullet()
    objects = [a for a in assets if a.kind == "object" and a.id in shapes]
    offsets = {k: np.asarray(v, np.float64).copy() for k, v in offsets.items()}
    client = pybullet.connect(pybullet.DIRECT)
    try:
        bodies, volume, bounds = {}, {}, {}
        for asset in objects:
            world = [transform_points(asset.pose, np.asarray(piece, np.float64)) for piece in shapes[asset.id]]
            bodies[asset.id] = [pybullet.createMultiBody(0, pybullet.createCollisionShape(
                pybullet.GEOM_MESH, vertices=piece.tolist(), physicsClientId=client), physicsClientId=client)
                for piece in world]
            every = np.vstack(world)
            bounds[asset.id] = np.stack([every.min(axis=0), every.max(axis=0)])
            volume[asset.id] = float(np.prod(np.ptp(every, axis=0)))

        def place(object_id):
            for body in bodies[object_id]:
                pybullet.resetBasePositionAndOrientation(body, offsets[object_id].tolist(), [0, 0, 0, 1],
                                                         physicsClientId=client)

        def deepest(a, b):  # (depth, normal pointing from b to a) of the two objects' deepest contact
            best = (0.0, None)
            for body_a in bodies[a]:
                for body_b in bodies[b]:
                    for point in pybullet.getClosestPoints(body_a, body_b, 0.0, physicsClientId=client):
                        if -point[8] > best[0]:
                            best = (-point[8], np.asarray(point[7], np.float64))
            return best

        def overlapping():  # (a, b, depth, normal) of every pair overlapping beyond the tolerance
            out = []
            for i, a in enumerate(objects):
                for b in objects[i + 1:]:
                    box_a, box_b = bounds[a.id] + offsets[a.id], bounds[b.id] + offsets[b.id]
                    if np.any(box_a[0] > box_b[1]) or np.any(box_b[0] > box_a[1]):
                        continue
                    depth, normal = deepest(a.id, b.id)
                    if depth > tolerance_m and normal is not None:
                        out.append((a.id, b.id, depth, normal))
            return out

        for object_id in bodies:
            place(object_id)
        for _ in range(rounds):
            moved = False
            for a, b, depth, normal in overlapping():
                if depth > MAX_SHAPE_PUSH_M:
                    continue
                # the smaller object moves, as a person would nudge it; never down into what holds it
                mover, push = (a, normal) if volume[a] <= volume[b] else (b, -normal)
                if push[2] < 0:
                    push = np.array([push[0], push[1], 0.0])
                    if np.linalg.norm(push) < 0.3:
                        continue
                    push /= np.linalg.norm(push)
                offsets[mover] = offsets[mover] + push * (depth + 5e-4)
                place(mover)
                moved = True
            if not moved:
                break
        glued = [(a, b, float(depth)) for a, b, depth, _ in overlapping()]
    finally:
        pybullet.disconnect(physicsClientId=client)
    return RestingShapes(offsets, glued)
