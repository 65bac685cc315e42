"""Procedural rooms and object layouts for the benchmark tiers.

A room is a floor, four walls and sometimes a ceiling (each a closed slab, instance value 1).
Objects are placed one by one with rejection: their footprints (the yaw box seen from above)
must not overlap, with a tier-dependent gap, and items on a table or box stay inside its top.
The exception is what a real room keeps under its tables: a table, desk or bench may get chairs
pushed in under its top and small floor objects (stools, bins, boxes, PC towers, bags) under it;
those are checked against its real meshes (sampled surface distances), not its footprint.
Every object rests exactly on its support: its bottom z equals the floor (0) or the holder's top.
"""

import os
import sys
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh

from backend.eval.synth import designs, furniture
from backend.eval.synth.furniture import Model
from backend.eval.synth.textures import Material, random_object_material, random_room_materials
from backend.geometry import OBB, transform_points, yaw_rotation

TIERS = ("sparse", "cluttered", "noisy", "scan", "one_sided")
WALL_THICKNESS = 0.1
TUCK_HOLDERS = ("table", "desk", "bench")
"""Categories with open space under their top: chairs are pushed in at tables and desks, small objects go under all."""
TUCK_GAP = (0.003, 0.02)
"""Clearance (m) between a tucked object and the furniture over it: at least the first; a pushed-in seat stops
within the second (pushed until it nearly touches, as a person leaves it)."""
SAMPLE_SPACING = 0.008
"""Mean spacing (m) of the surface samples the tuck clearance is measured on (with the occupancy test both
ways, a part entering the other object more than a few millimetres is caught wherever it enters)."""
DEFAULT_MESH_ROOT = Path(os.environ.get(
    "FIRE3D_SHARED_DATA", Path(__file__).resolve().parents[3].parent / "shared" / "data")) / "object_meshes"
"""Third-party meshes (ShapeNet-style chairs, real-item scans) that rooms include when the folder is present."""
OWN_SHAPES_ENV = "FIRE3D_SYNTH_OWN_SHAPES"
"""Set to 1, rooms use only our own shapes even where DEFAULT_MESH_ROOT exists: the core test suite sets it,
so its rooms are the same with or without the shared data beside the project."""


@dataclass(frozen=True)
class TierLayout:
    """How densely a tier packs its room."""

    floor_gap: float
    """Least gap between footprints of objects on the floor (m)."""
    item_gap: float
    """Least gap between items sharing a table or box top (m)."""
    wall_gap: float
    p_item: float
    """Chance that a new object goes on a table or box instead of the floor."""
    p_touch: float
    """Chance that a new floor object is pushed against an existing one (0–1 cm gap)."""
    area_per_object: float
    """Floor area (m²) the room offers per object; rooms grow (up to 7 m a side) to give it."""
    p_tuck: float
    """Chance that a table, desk or bench just placed gets something under its top (then again for a second
    and a third)."""


LAYOUTS = {
    "sparse": TierLayout(0.35, 0.08, 0.10, 0.15, 0.0, 1.8, 0.7),
    "cluttered": TierLayout(0.05, 0.01, 0.02, 0.35, 0.40, 0.8, 0.8),
    "noisy": TierLayout(0.15, 0.04, 0.05, 0.25, 0.10, 1.2, 0.7),
    "scan": TierLayout(0.15, 0.04, 0.05, 0.25, 0.15, 1.2, 0.7),
    "one_sided": TierLayout(0.20, 0.05, 0.05, 0.25, 0.15, 1.3, 0.7),
}


@dataclass
class SceneObject:
    """One placed object: closed parts in its object frame, and the pose placing that frame."""

    id: str
    category: str
    parts: list[trimesh.Trimesh]
    material: Material
    pose: np.ndarray
    """4×4 object-to-world; the object frame's origin is the bottom centre of its box."""
    support: str
    """``floor`` or the id of the object it stands on."""
    source: str = "procedural"
    can_hold_items: bool = False
    support_z: float | None = None
    """Height of the surface it stands on (None: the floor, or the holder's top)."""
    tucked_under: str | None = None
    """The id of the table, desk or bench whose top it stands under (on the floor), if any."""

    @cached_property
    def extents(self) -> np.ndarray:
        """Size of the parts' bounding box in the object frame (parts never change after placement)."""
        lo, hi = np.min([p.bounds[0] for p in self.parts], axis=0), np.max([p.bounds[1] for p in self.parts], axis=0)
        return hi - lo

    @property
    def yaw(self) -> float:
        return float(np.arctan2(self.pose[1, 0], self.pose[0, 0]))

    @property
    def top_z(self) -> float:
        return float(self.pose[2, 3] + self.extents[2])

    @property
    def obb(self) -> OBB:
        center = self.pose[:3, 3] + np.array([0.0, 0.0, self.extents[2] / 2])
        return OBB.from_yaw(center, self.yaw, self.extents)

    def world_mesh(self) -> trimesh.Trimesh:
        mesh = trimesh.util.concatenate(self.parts)
        mesh.apply_transform(self.pose)
        return mesh


@dataclass
class Room:
    size: tuple[float, float]
    """Inner floor size (x, y) in metres; the floor is centred on the origin at z = 0."""
    height: float
    has_ceiling: bool
    materials: dict[str, Material]

    def structure(self) -> dict[str, trimesh.Trimesh]:
        """Closed slabs named by what they are: floor, walls, ceiling."""
        lx, ly = self.size
        t, h = WALL_THICKNESS, self.height
        slabs = {"floor": ([lx + 2 * t, ly + 2 * t, t], [0, 0, -t / 2]),
                 "wall_x0": ([t, ly + 2 * t, h + 2 * t], [-lx / 2 - t / 2, 0, h / 2]),
                 "wall_x1": ([t, ly + 2 * t, h + 2 * t], [lx / 2 + t / 2, 0, h / 2]),
                 "wall_y0": ([lx, t, h + 2 * t], [0, -ly / 2 - t / 2, h / 2]),
                 "wall_y1": ([lx, t, h + 2 * t], [0, ly / 2 + t / 2, h / 2])}
        if self.has_ceiling:
            slabs["ceiling"] = ([lx + 2 * t, ly + 2 * t, t], [0, 0, h + t / 2])
        return {name: trimesh.creation.box(extents=e, transform=trimesh.transformations.translation_matrix(c))
                for name, (e, c) in slabs.items()}

    def material_of(self, name: str) -> Material:
        return self.materials["wall" if name.startswith("wall") else name]


@dataclass
class Scene:
    tier: str
    seed: int
    room: Room
    objects: list[SceneObject]
    light: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 2.4]))
    """Point light position (m) used by both renderers."""


@dataclass
class _Rect:
    """A footprint: centre (2,), axes (2, 2) as columns, half sizes (2,)."""

    center: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def corners(self) -> np.ndarray:
        s = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
        return self.center + (s * self.half) @ self.axes.T


def _footprint(obj: SceneObject) -> _Rect:
    obb = obj.obb
    return _Rect(obb.center[:2], obb.rotation[:2, :2], obb.extents[:2] / 2)


def _overlap(a: _Rect, b: _Rect, gap: float) -> bool:
    """Separating-axis test: True when the rectangles come closer than ``gap``."""
    d = b.center - a.center
    for axis in np.concatenate([a.axes.T, b.axes.T]):
        ra = np.sum(a.half * np.abs(a.axes.T @ axis))
        rb = np.sum(b.half * np.abs(b.axes.T @ axis))
        if abs(d @ axis) > ra + rb + gap:
            return False
    return True


def _inside(inner: _Rect, outer: _Rect, margin: float) -> bool:
    local = (inner.corners() - outer.center) @ outer.axes
    return bool(np.all(np.abs(local) <= outer.half - margin))


class _Surface:
    """An object's surface for clearance tests: points sampled on it and a distance query, in its object frame."""

    def __init__(self, parts: list[trimesh.Trimesh]):
        mesh = trimesh.util.concatenate(parts)
        count = int(np.clip(mesh.area / SAMPLE_SPACING ** 2, 2000, 200_000))
        self.points = trimesh.sample.sample_surface(mesh, count, seed=0)[0]
        self.bounds = self.points.min(axis=0) - TUCK_GAP[1], self.points.max(axis=0) + TUCK_GAP[1]
        self.closed = all(p.is_watertight for p in parts)
        """Occupancy (inside or not) is defined only when every part is closed (not for the ShapeNet chairs)."""
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))


def _clearance(pose_a: np.ndarray, surface_a: _Surface, pose_b: np.ndarray, surface_b: _Surface) -> float:
    """Least distance (m) between two posed surfaces, up to about TUCK_GAP[1]; 0 when one enters the other.

    Measured both ways (a's samples to b's triangles, b's to a's), so a thin part crossing the other's
    surface is caught as well as a corner poking into it."""
    least = np.inf
    for pose_p, pose_q, surface_p, surface_q in ((pose_a, pose_b, surface_a, surface_b),
                                                 (pose_b, pose_a, surface_b, surface_a)):
        points = transform_points(np.linalg.inv(pose_q) @ pose_p, surface_p.points)
        lo, hi = surface_q.bounds
        points = points[np.all((points >= lo) & (points <= hi), axis=1)]  # only what is near q matters
        if not len(points):
            continue
        query = o3d.core.Tensor(points.astype(np.float32))
        if surface_q.closed and surface_q.scene.compute_occupancy(query).numpy().any():
            return 0.0
        least = min(least, float(surface_q.scene.compute_distance(query).numpy().min()))
    return least


def _sweep(pose_a: np.ndarray, surface_a: _Surface, pose_b: np.ndarray, surface_b: _Surface,
           direction: np.ndarray) -> float:
    """How far (m) ``a`` moves along the world ``direction`` (unit) before its surface meets ``b``'s (inf: never).

    Rays from a's samples along the direction onto b, and from b's samples against it onto a."""
    least = np.inf
    for pose_p, pose_q, surface_p, surface_q, towards in ((pose_a, pose_b, surface_a, surface_b, direction),
                                                          (pose_b, pose_a, surface_b, surface_a, -direction)):
        points = transform_points(np.linalg.inv(pose_q) @ pose_p, surface_p.points)
        rays = np.hstack([points, np.broadcast_to(pose_q[:3, :3].T @ towards, points.shape)]).astype(np.float32)
        least = min(least, float(surface_q.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().min()))
    return least


def _pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = yaw_rotation(yaw)
    T[:3, 3] = [x, y, z]
    return T


class _Layout:
    """Rejection placement of objects in one room."""

    def __init__(self, rng: np.random.Generator, tier: str, split: str, room: Room, mesh_root: Path | None):
        self.rng, self.cfg, self.room, self.mesh_root = rng, LAYOUTS[tier], room, mesh_root
        self.split = split
        self.max_objects: int | None = None
        """An exact object count asked for: shelf items stop there (a drawn count lets them come on top)."""
        self.objects: list[SceneObject] = []
        self.counts: dict[str, int] = {}
        self.surfaces: dict[str, _Surface] = {}
        """Sampled surfaces of the tables, desks and benches, by id, for the clearance tests of what goes under them."""
        half = np.array(room.size) / 2
        self.room_rect = _Rect(np.zeros(2), np.eye(2), half)

    def _random_yaw(self) -> float:
        if self.rng.random() < 0.5:  # furniture is often aligned with the walls
            return float(self.rng.integers(4) * np.pi / 2 + self.rng.normal(0, np.radians(3)))
        return float(self.rng.uniform(-np.pi, np.pi))

    def _new_object(self, model: Model, pose: np.ndarray, support: str) -> SceneObject:
        model = furniture.centered(model)
        n = self.counts.get(model.category, 0)
        return SceneObject(f"{model.category}_{n}", model.category, model.parts,
                           random_object_material(self.rng, model.category), pose, support, model.source,
                           model.can_hold_items)

    def _accept(self, obj: SceneObject) -> None:
        self.counts[obj.category] = self.counts.get(obj.category, 0) + 1
        self.objects.append(obj)

    def _floor_ok(self, candidate: SceneObject, gap: float) -> bool:
        rect = _footprint(candidate)
        if not _inside(rect, self.room_rect, self.cfg.wall_gap):
            return False
        return not any(_overlap(rect, _footprint(o), gap) for o in self.objects if o.support == "floor")

    def _tuck_ok(self, candidate: SceneObject, holder: SceneObject) -> bool:
        """Inside the room and clear of every floor object's footprint but the holder's (checked on its meshes)."""
        rect = _footprint(candidate)
        if not _inside(rect, self.room_rect, self.cfg.wall_gap):
            return False
        return not any(_overlap(rect, _footprint(o), self.cfg.item_gap) for o in self.objects
                       if o.support == "floor" and o is not holder)

    def _surface(self, obj: SceneObject) -> _Surface:
        if obj.id not in self.surfaces:
            self.surfaces[obj.id] = _Surface(obj.parts)
        return self.surfaces[obj.id]

    def tuck_under(self, holder: SceneObject) -> None:
        """Maybe put something under a table, desk or bench just placed (then maybe more, up to three)."""
        for _ in range(3):
            if self.rng.random() >= self.cfg.p_tuck:
                return
            if self.max_objects is not None and len(self.objects) >= self.max_objects:
                return
            pushed = holder.category in ("table", "desk") and self.rng.random() < 0.6
            for _ in range(3):  # another model when this one does not fit (a stool too tall for a bench)
                model = furniture.centered(designs.pick(self.rng, self.split, "floor", self.mesh_root,
                                                        tuck="pushed_in" if pushed else "under"))
                if (self._push_in if pushed else self._slip_under)(holder, model):
                    break

    def _push_in(self, holder: SceneObject, model: Model) -> bool:
        """A seat facing the holder, pushed in under its top until it nearly touches (its back at the edge)."""
        surface = _Surface(model.parts)
        for _ in range(6):
            axis = 1 if self.rng.random() < 0.8 else 0  # mostly at a long side (normal along the short axis)
            candidate = self._pushed_in_at(holder, model, surface, axis, 1.0 if self.rng.random() < 0.5 else -1.0)
            if candidate is not None:
                candidate.tucked_under = holder.id
                self._accept(candidate)
                return True
        return False

    def _pushed_in_at(self, holder: SceneObject, model: Model, surface: _Surface, axis: int,
                      sign: float) -> SceneObject | None:
        """The seat pushed in from one side of the holder (normal along its footprint's ``axis``), or None."""
        rect, surface_holder = _footprint(holder), self._surface(holder)
        normal, tangent = rect.axes[:, axis] * sign, rect.axes[:, 1 - axis]
        yaw = float(np.arctan2(-normal[1], -normal[0]) - np.pi / 2 + self.rng.normal(0, 0.03))
        probe = _footprint(self._new_object(model, _pose(0, 0, 0, yaw), "floor"))
        half_n = np.abs(probe.axes.T @ normal) @ probe.half  # its half sizes along the holder's axes
        half_t = np.abs(probe.axes.T @ tangent) @ probe.half
        start = rect.half[axis] + half_n + 0.02  # 2 cm clear of the top's edge

        def at(depth: float, slide: float) -> np.ndarray:
            xy = rect.center + normal * (start - depth) + tangent * slide
            return _pose(xy[0], xy[1], 0.0, yaw)

        # Of a few places along the side, the one where it goes in furthest (between the legs, into a
        # desk's knee space) by a sweep of its samples; that can miss an edge meeting an edge, so the
        # push is then checked on the real meshes every 2 cm and the contact found to 2 mm. It goes in up
        # to a random depth (its far edge never past the top's edge), or stops 3–17 mm short of touching.
        target = 0.02 + 2 * half_n * self.rng.uniform(0.6, 1.0)
        slides = max(rect.half[1 - axis] - half_t, 0.0) * self.rng.uniform(-1, 1, 4)
        push = -np.r_[normal, 0.0]
        reach, slide = max((_sweep(at(0.0, x), surface, holder.pose, surface_holder, push), x) for x in slides)

        def clear(depth: float) -> bool:
            return _clearance(at(depth, slide), surface, holder.pose, surface_holder) >= TUCK_GAP[0]

        free, blocked = 0.0, (reach if reach < target else None)
        for step in np.arange(0.02, min(reach, target), 0.02):
            if not clear(step):
                blocked = step
                break
            free = step
        while blocked is not None and blocked - free > 0.002:
            mid = (free + blocked) / 2
            free, blocked = (mid, blocked) if clear(mid) else (free, mid)
        stopped = blocked is not None
        depth = free - self.rng.uniform(0.0, 0.012) if stopped else target
        if depth - 0.02 < min(0.10, half_n):  # it must get well under the top, not stop at its edge
            return None
        candidate = self._new_object(model, at(depth, slide), "floor")
        gap = _clearance(candidate.pose, surface, holder.pose, surface_holder)
        if (stopped and gap > TUCK_GAP[1]) or gap < TUCK_GAP[0] or not self._tuck_ok(candidate, holder):
            return None
        return candidate

    def _slip_under(self, holder: SceneObject, model: Model) -> bool:
        """A small floor object with its centre under the holder's top, clear of its legs and underside."""
        top, surface_holder = _footprint(holder), self._surface(holder)
        surface = _Surface(model.parts)
        for _ in range(25):
            if self.rng.random() < 0.6:  # mostly square to the holder
                yaw = holder.yaw + float(self.rng.integers(4)) * np.pi / 2 + self.rng.normal(0, 0.05)
            else:
                yaw = float(self.rng.uniform(-np.pi, np.pi))
            xy = top.center + top.axes @ (self.rng.uniform(-1, 1, 2) * top.half)
            candidate = self._new_object(model, _pose(xy[0], xy[1], 0.0, yaw), "floor")
            if not self._tuck_ok(candidate, holder):
                continue
            if _clearance(candidate.pose, surface, holder.pose, surface_holder) < TUCK_GAP[0]:
                continue
            candidate.tucked_under = holder.id
            self._accept(candidate)
            return True
        return False

    def _floor_model(self) -> Model:
        return designs.pick(self.rng, self.split, "floor", self.mesh_root)

    def place_on_floor(self, gap: float, model: Model | None = None) -> bool:
        model = model or self._floor_model()
        for _ in range(30):
            yaw = self._random_yaw()
            x, y = self.rng.uniform(-1, 1, 2) * np.array(self.room.size) / 2
            cand = self._new_object(model, _pose(x, y, 0.0, yaw), "floor")
            if self._floor_ok(cand, gap):
                self._accept(cand)
                if cand.category == "shelf":
                    self.fill_shelf(cand)
                if cand.category in TUCK_HOLDERS:
                    self.tuck_under(cand)
                return True
        return False

    def fill_shelf(self, shelf: SceneObject) -> None:
        """Items on the shelf's boards, each a separate object resting on the shelf."""
        model = Model("shelf", shelf.parts)
        for item, bottom in furniture.shelf_items(self.rng, model):
            if self.max_objects is not None and len(self.objects) >= self.max_objects:
                break
            pose = shelf.pose @ _pose(*bottom, self.rng.normal(0, 0.03))
            obj = self._new_object(item, pose, shelf.id)
            obj.support_z = float(shelf.pose[2, 3] + bottom[2])
            self._accept(obj)

    def _item_model(self, holder: SceneObject) -> Model:
        if holder.category == "desk" and self.rng.random() < 0.7:
            return designs.pick(self.rng, self.split, "desk", self.mesh_root)
        return designs.pick(self.rng, self.split, "table", self.mesh_root)

    def place_on_holder(self) -> bool:
        holders = [o for o in self.objects if o.can_hold_items and o.support == "floor" and o.tucked_under is None]
        if not holders:
            return False
        holder = holders[int(self.rng.integers(len(holders)))]
        top = _footprint(holder)
        stacking = holder.category == "box"
        model = furniture.box(self.rng) if stacking else self._item_model(holder)
        for _ in range(20):
            yaw = holder.yaw + self.rng.normal(0, 0.1) if stacking else self._random_yaw()
            xy = top.center + top.axes @ (self.rng.uniform(-1, 1, 2) * top.half * 0.8)
            cand = self._new_object(model, _pose(xy[0], xy[1], holder.top_z, yaw), holder.id)
            rect = _footprint(cand)
            if not _inside(rect, top, 0.01):
                continue
            if any(_overlap(rect, _footprint(o), self.cfg.item_gap) for o in self.objects
                   if o.support == holder.id and o.support_z is None):
                continue
            if any(_overlap(rect, _footprint(o), self.cfg.item_gap) for o in self.objects
                   if o.tucked_under == holder.id and o.top_z > holder.top_z):  # a pushed-in chair's back
                continue
            self._accept(cand)
            return True
        return False

    def place_touching(self, anchor: SceneObject | None = None) -> bool:
        """A seat pushed against a table or desk, or a box against another object, 0–1 cm apart."""
        anchors = [anchor] if anchor else [o for o in self.objects if o.support == "floor"]
        if not anchors:
            return False
        anchor = anchors[int(self.rng.integers(len(anchors)))]
        rect = _footprint(anchor)
        if anchor.category in ("table", "desk"):
            model = designs.pick(self.rng, self.split, "floor", self.mesh_root, seats_only=True)
        else:
            model = furniture.box(self.rng)
        model = furniture.centered(model)
        for _ in range(10):
            side = int(self.rng.integers(4))
            axis, sign = side % 2, (1.0 if side < 2 else -1.0)
            normal = rect.axes[:, axis] * sign
            # Seats face the table (their local +Y is forward); boxes keep the anchor's yaw.
            if model.category != "box":
                yaw = float(np.arctan2(-normal[1], -normal[0]) - np.pi / 2)
            else:
                yaw = float(np.arctan2(rect.axes[1, 0], rect.axes[0, 0]))
            probe = _footprint(self._new_object(model, _pose(0, 0, 0, yaw), "floor"))
            tangent = rect.axes[:, 1 - axis]
            half_new = np.abs(probe.axes.T @ normal) @ probe.half  # its half size along the anchor's axes
            half_new_t = np.abs(probe.axes.T @ tangent) @ probe.half
            slide = max(rect.half[1 - axis] - half_new_t, 0.0) * self.rng.uniform(-1, 1)
            offset = rect.half[axis] + half_new + self.rng.uniform(0.002, 0.01)
            xy = rect.center + normal * offset + tangent * slide
            cand = self._new_object(model, _pose(xy[0], xy[1], 0.0, yaw), "floor")
            if self._floor_ok(cand, 0.001):
                self._accept(cand)
                return True
        return False


_warned_missing: set[str] = set()


def build_scene(tier: str, seed: int, n_objects: int | None = None,
                mesh_root: Path | None = DEFAULT_MESH_ROOT, split: str | None = None) -> Scene:
    """Lay out one benchmark room; the same (tier, seed, n_objects, split) always gives the same scene.

    ``split`` (``dev``/``test``, see designs.py) picks the designs; None takes the seed's split.
    ``mesh_root`` None builds from our own shapes only; so does the default when FIRE3D_SYNTH_OWN_SHAPES=1.
    """
    if tier not in TIERS:
        raise ValueError(f"unknown tier {tier!r}: choose one of {', '.join(TIERS)}")
    split = split or designs.split_of_seed(seed)
    if split not in designs.SPLITS:
        raise ValueError(f"unknown split {split!r}: choose one of {', '.join(designs.SPLITS)}")
    rng = np.random.default_rng([seed, TIERS.index(tier), n_objects or 0])
    n = int(rng.integers(6, 17)) if n_objects is None else int(n_objects)
    cfg = LAYOUTS[tier]
    size = rng.uniform(3.5, 7.0, 2)
    need = n * cfg.area_per_object * (1 - cfg.p_item)
    if size.prod() < need:
        size = np.minimum(size * np.sqrt(need / size.prod()), 7.0)
    height = float(rng.uniform(2.5, 3.0))
    room = Room((float(size[0]), float(size[1])), height, bool(rng.random() < 0.5), random_room_materials(rng))
    if mesh_root is DEFAULT_MESH_ROOT and os.environ.get(OWN_SHAPES_ENV) == "1":
        mesh_root = None
    if mesh_root is not None and not Path(mesh_root).is_dir():
        if str(mesh_root) not in _warned_missing:
            _warned_missing.add(str(mesh_root))
            print(f"note: {mesh_root} is absent: rooms are built without the ShapeNet chairs and real items "
                  "(set FIRE3D_SHARED_DATA to the shared data folder to include them)", file=sys.stderr)
        mesh_root = None
    layout = _Layout(rng, tier, split, room, Path(mesh_root) if mesh_root else None)
    layout.max_objects = n_objects

    gap = cfg.floor_gap
    if tier in ("cluttered", "scan") and n >= 2:
        # Every cluttered room has the hard cases: a table with an item on it and a chair pushed against it.
        desk_or_table = furniture.desk(rng) if rng.random() < 0.4 else furniture.table(rng)
        first = len(layout.objects)
        while not layout.place_on_floor(gap, desk_or_table):
            gap *= 0.5
        table = layout.objects[first]  # not the last: what was tucked under it comes after it
        for _ in range(50):  # (what went under the table may already make up an exact count)
            if len(layout.objects) >= n or layout.place_on_holder():
                break
        if n >= 3:
            for _ in range(50):
                if len(layout.objects) >= n or layout.place_touching(table):
                    break
    failures = 0
    while len(layout.objects) < n:
        r = rng.random()
        if r < cfg.p_item:
            ok = layout.place_on_holder() or layout.place_on_floor(gap)
        elif r < cfg.p_item + cfg.p_touch * (1 - cfg.p_item):
            ok = layout.place_touching() or layout.place_on_floor(gap)
        else:
            ok = layout.place_on_floor(gap)
        failures = 0 if ok else failures + 1
        if failures >= 20:  # room full at this gap: pack tighter rather than give up
            gap, failures = gap * 0.5, 0
            if gap < 1e-3:
                raise RuntimeError(f"cannot fit {n} objects in a {size[0]:.1f}×{size[1]:.1f} m room (seed {seed})")
    light = np.array([rng.uniform(-0.3, 0.3) * size[0], rng.uniform(-0.3, 0.3) * size[1], height - 0.3])
    return Scene(tier, seed, room, layout.objects, light)
