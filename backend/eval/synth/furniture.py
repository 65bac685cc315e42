"""Procedural furniture and real object meshes, built in the object frame (DESIGN.md).

Every model is a list of closed (watertight) parts in its object frame: origin at the bottom
centre of its box, +Z up, resting on z = 0. The GT mesh is the concatenation of the parts,
so each part stays a separate closed component (``trimesh.Trimesh.split`` recovers them).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh


@dataclass
class Model:
    """A furniture model before it is placed in a room."""

    category: str
    parts: list[trimesh.Trimesh]
    source: str = "procedural"
    """``procedural`` or the path of the real mesh it came from."""
    can_hold_items: bool = False
    """True for surfaces other objects may rest on (table tops, box tops)."""

    @property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.util.concatenate(self.parts)

    @property
    def extents(self) -> np.ndarray:
        return self.mesh.extents


def _box(extents, center) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _cylinder(radius: float, z0: float, z1: float, xy=(0.0, 0.0), sections: int = 24) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections,
                                     transform=trimesh.transformations.translation_matrix([*xy, (z0 + z1) / 2]))


def _frustum(r0: float, r1: float, z0: float, z1: float, sections: int = 24) -> trimesh.Trimesh:
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    pts = np.concatenate([np.c_[ring * r0, np.full(sections, z0)], np.c_[ring * r1, np.full(sections, z1)]])
    return trimesh.convex.convex_hull(pts)


def _legs(half_x: float, half_y: float, z_top: float, round_legs: bool, size: float) -> list[trimesh.Trimesh]:
    corners = [(sx * half_x, sy * half_y) for sx in (-1, 1) for sy in (-1, 1)]
    if round_legs:
        return [_cylinder(size / 2, 0.0, z_top, xy) for xy in corners]
    return [_box([size, size, z_top], [x, y, z_top / 2]) for x, y in corners]


def table(rng: np.random.Generator) -> Model:
    length, width = rng.uniform(0.8, 1.6), rng.uniform(0.6, 0.9)
    height, top = rng.uniform(0.70, 0.78), rng.uniform(0.03, 0.05)
    leg = rng.uniform(0.04, 0.06)
    inset = rng.uniform(0.04, 0.08)
    parts = [_box([length, width, top], [0, 0, height - top / 2])]
    parts += _legs(length / 2 - inset, width / 2 - inset, height - top, bool(rng.random() < 0.4), leg)
    return Model("table", parts, can_hold_items=True)


def coffee_table(rng: np.random.Generator) -> Model:
    length, width = rng.uniform(0.7, 1.1), rng.uniform(0.45, 0.65)
    height, top = rng.uniform(0.38, 0.48), 0.04
    parts = [_box([length, width, top], [0, 0, height - top / 2])]
    parts += _legs(length / 2 - 0.05, width / 2 - 0.05, height - top, bool(rng.random() < 0.5), 0.045)
    return Model("table", parts, can_hold_items=True)


def chair(rng: np.random.Generator) -> Model:
    """Seat, four legs and a back along the -Y edge (the chair faces +Y)."""
    seat_w, seat_d = rng.uniform(0.40, 0.50), rng.uniform(0.40, 0.48)
    seat_h, seat_t = rng.uniform(0.42, 0.48), 0.04
    back_h, back_t = rng.uniform(0.35, 0.50), 0.03
    leg = rng.uniform(0.03, 0.04)
    parts = [_box([seat_w, seat_d, seat_t], [0, 0, seat_h - seat_t / 2])]
    parts += _legs(seat_w / 2 - leg, seat_d / 2 - leg, seat_h - seat_t, bool(rng.random() < 0.3), leg)
    parts.append(_box([seat_w, back_t, back_h], [0, -seat_d / 2 + back_t / 2, seat_h + back_h / 2]))
    return Model("chair", parts)


def cabinet(rng: np.random.Generator) -> Model:
    length, depth, height = rng.uniform(0.5, 1.2), rng.uniform(0.35, 0.6), rng.uniform(0.6, 1.2)
    plinth = 0.06
    parts = [_box([length - 0.04, depth - 0.04, plinth], [0, 0, plinth / 2]),
             _box([length, depth, height - plinth], [0, 0, plinth + (height - plinth) / 2])]
    # Door handles on the front (+Y) face: one door off-centre, or two meeting in the middle.
    handle_xs = [-0.06, 0.06] if length > 0.7 else [length * 0.35]
    for x in handle_xs:
        parts.append(_box([0.02, 0.02, 0.12], [x, depth / 2 + 0.01, height * 0.7]))
    return Model("cabinet", parts)


def shelf(rng: np.random.Generator) -> Model:
    length, depth, height = rng.uniform(0.6, 1.2), rng.uniform(0.25, 0.40), rng.uniform(0.9, 1.9)
    t = 0.02
    inner = length - 2 * t
    parts = [_box([t, depth, height], [sx * (length - t) / 2, 0, height / 2]) for sx in (-1, 1)]
    parts.append(_box([inner, t, height], [0, -depth / 2 + t / 2, height / 2]))
    n_boards = int(rng.integers(2, 5)) + 2
    for z in np.linspace(0.0, height - t, n_boards):
        parts.append(_box([inner, depth - t, t], [0, t / 2, z + t / 2]))
    return Model("shelf", parts)


def box(rng: np.random.Generator, small: bool = False) -> Model:
    if small:
        ext = [rng.uniform(0.08, 0.25), rng.uniform(0.08, 0.2), rng.uniform(0.05, 0.2)]
    else:
        ext = [rng.uniform(0.25, 0.6), rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.5)]
    return Model("box", [_box(ext, [0, 0, ext[2] / 2])], can_hold_items=not small)


def mug(rng: np.random.Generator) -> Model:
    r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
    body = _cylinder(r, 0.0, h)
    handle = _box([0.015, 0.05, h * 0.6], [r + 0.0075, 0, h / 2])
    return Model("mug", [body, handle])


def lamp(rng: np.random.Generator, on_table: bool = False) -> Model:
    scale = 0.3 if on_table else 1.0
    base_r, base_h = rng.uniform(0.10, 0.15) * (0.7 if on_table else 1.0), 0.03
    pole_h = rng.uniform(1.15, 1.5) * scale
    shade_h = rng.uniform(0.2, 0.3) * (0.6 if on_table else 1.0)
    shade_r = rng.uniform(0.15, 0.2) * (0.6 if on_table else 1.0)
    parts = [_cylinder(base_r, 0.0, base_h),
             _cylinder(0.012 if not on_table else 0.008, base_h, base_h + pole_h, sections=12),
             _frustum(shade_r, shade_r * 0.6, base_h + pole_h, base_h + pole_h + shade_h)]
    return Model("lamp", parts)


# Real item meshes in ../shared/data/object_meshes (README.txt there): relative path, category,
# source up axis, size range of the longest side in metres, placed on tables (the ShapeNet
# chairs are designs of their own, see SHAPENET_CHAIRS).
REAL_MESHES = [
    ("common3d/cow.obj", "toy", "y", (0.20, 0.32), True),
    ("common3d/spot/spot_triangulated.obj", "toy", "y", (0.18, 0.28), True),
    ("trimesh_models/fuze.obj", "bottle", "z", (0.18, 0.26), True),
]


def _load_real(path: Path, up: str) -> trimesh.Trimesh:
    loaded = trimesh.load(path, force="mesh")
    mesh = trimesh.Trimesh(np.asarray(loaded.vertices), np.asarray(loaded.faces), process=True)
    mesh.merge_vertices(digits_vertex=5)  # texture seams split vertices; merge to close the surface
    if up == "y":
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return mesh


_REAL_CACHE: dict[Path, trimesh.Trimesh] = {}


def real_mesh(rng: np.random.Generator, root: Path, on_table: bool) -> Model | None:
    """A real mesh from ``root`` scaled to a real size, or None when none fits or is present."""
    choices = [m for m in REAL_MESHES if m[4] == on_table and (root / m[0]).is_file()]
    if not choices:
        return None
    rel, category, up, (lo, hi), _ = choices[int(rng.integers(len(choices)))]
    path = root / rel
    if path not in _REAL_CACHE:
        _REAL_CACHE[path] = _load_real(path, up)
    mesh = _REAL_CACHE[path].copy()
    size = rng.uniform(lo, hi)
    ref = mesh.extents[2] if category == "chair" else mesh.extents.max()  # chairs sized by height
    mesh.apply_scale(size / ref)
    return Model(category, [mesh], source=str(rel))


def centered(model: Model) -> Model:
    """Shift the parts so the model's bounding box is centred in x/y with its bottom at z = 0."""
    lo, hi = model.mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    parts = [p.copy() for p in model.parts]
    for p in parts:
        p.apply_translation(shift)
    return Model(model.category, parts, model.source, model.can_hold_items)


# --------------------------------------------------------------------------- broader designs
# Seats, desks and room clutter the perception was not designed around (issue 9). Each is a
# list of closed parts like the models above; many parts meet at joints a crease cut would sever.


def _ring_star(n_arms: int, length: float, z: float, thickness: float, width: float) -> list[trimesh.Trimesh]:
    """``n_arms`` flat arms radiating from the centre (an office chair's five-star base)."""
    arms = []
    for k in range(n_arms):
        a = 2 * np.pi * k / n_arms
        arm = _box([length, width, thickness], [length / 2, 0, z])
        arm.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
        arms.append(arm)
    return arms


def spindle_chair(rng: np.random.Generator) -> Model:
    """A four-legged chair whose back is two posts and a few rails (open back), facing +Y."""
    seat_w, seat_d = rng.uniform(0.40, 0.48), rng.uniform(0.40, 0.46)
    seat_h, seat_t = rng.uniform(0.43, 0.47), 0.035
    leg = rng.uniform(0.028, 0.035)
    back_h = rng.uniform(0.40, 0.50)
    parts = [_box([seat_w, seat_d, seat_t], [0, 0, seat_h - seat_t / 2])]
    parts += _legs(seat_w / 2 - leg, seat_d / 2 - leg, seat_h - seat_t, True, leg)
    y = -seat_d / 2 + leg / 2
    for sx in (-1, 1):
        parts.append(_box([leg, leg, back_h], [sx * (seat_w / 2 - leg / 2), y, seat_h + back_h / 2]))
    for z in np.linspace(seat_h + 0.15, seat_h + back_h - 0.03, int(rng.integers(2, 4))):
        parts.append(_box([seat_w - 2 * leg, 0.02, 0.05], [0, y, z]))
    return Model("chair", parts)


def swivel_chair(rng: np.random.Generator) -> Model:
    """An office chair: five-star base on castors, gas lift, seat, a back on a stem, maybe armrests."""
    star = rng.uniform(0.30, 0.34)
    seat_w, seat_d = rng.uniform(0.46, 0.52), rng.uniform(0.44, 0.50)
    seat_h, seat_t = rng.uniform(0.46, 0.52), rng.uniform(0.06, 0.09)
    parts = [_cylinder(0.022, 0.0, 0.05, (star * np.cos(a), star * np.sin(a)), sections=10)
             for a in 2 * np.pi * np.arange(5) / 5]  # castors
    parts += _ring_star(5, star + 0.02, 0.07, 0.035, 0.05)
    parts.append(_cylinder(0.04, 0.05, 0.11))                       # hub
    parts.append(_cylinder(0.025, 0.11, seat_h - seat_t))          # gas lift
    parts.append(_box([seat_w, seat_d, seat_t], [0, 0, seat_h - seat_t / 2]))
    back_h, back_z = rng.uniform(0.40, 0.60), seat_h + rng.uniform(0.08, 0.14)
    stem_z0, stem_z1 = seat_h - 0.05, back_z + 0.05  # the stem from under the seat up into the back
    parts.append(_box([0.05, 0.03, stem_z1 - stem_z0], [0, -seat_d / 2 - 0.015, (stem_z0 + stem_z1) / 2]))
    parts.append(_box([seat_w * 0.95, 0.06, back_h], [0, -seat_d / 2 - 0.045, back_z + back_h / 2]))
    if rng.random() < 0.6:
        for sx in (-1, 1):
            x = sx * (seat_w / 2 - 0.03)
            parts.append(_box([0.03, 0.03, 0.2], [x, -0.02, seat_h + 0.1]))
            parts.append(_box([0.06, 0.25, 0.03], [x, -0.02, seat_h + 0.215]))
    return Model("chair", parts)


def stool(rng: np.random.Generator) -> Model:
    """A round seat on three or four splayed legs with a footrest ring of rails."""
    r, h = rng.uniform(0.16, 0.20), rng.uniform(0.45, 0.70)
    n = int(rng.integers(3, 5))
    parts = [_cylinder(r, h - 0.04, h)]
    for k in range(n):
        a = 2 * np.pi * k / n
        top, foot = np.array([np.cos(a), np.sin(a)]) * r * 0.7, np.array([np.cos(a), np.sin(a)]) * r * 1.05
        pts = [np.r_[foot + d, 0.0] for d in ((-0.015, -0.015), (0.015, -0.015), (0.015, 0.015), (-0.015, 0.015))]
        pts += [np.r_[top + d, h - 0.04] for d in ((-0.015, -0.015), (0.015, -0.015), (0.015, 0.015), (-0.015, 0.015))]
        parts.append(trimesh.convex.convex_hull(np.array(pts)))
    rail_z = h * 0.35
    rr = r * (0.7 + 0.35 * (1 - rail_z / h))
    for k in range(n):
        a0, a1 = 2 * np.pi * k / n, 2 * np.pi * (k + 1) / n
        p0, p1 = np.array([np.cos(a0), np.sin(a0)]) * rr, np.array([np.cos(a1), np.sin(a1)]) * rr
        mid, vec = (p0 + p1) / 2, p1 - p0
        rail = _box([np.linalg.norm(vec), 0.02, 0.02], [0, 0, 0])
        rail.apply_transform(trimesh.transformations.rotation_matrix(np.arctan2(vec[1], vec[0]), [0, 0, 1]))
        rail.apply_translation([mid[0], mid[1], rail_z])
        parts.append(rail)
    return Model("stool", parts)


def bar_stool(rng: np.random.Generator) -> Model:
    """A round seat on one pole standing on a disc, with a footrest ring half way up."""
    r, h = rng.uniform(0.17, 0.21), rng.uniform(0.60, 0.78)
    parts = [_cylinder(rng.uniform(0.20, 0.25), 0.0, 0.025), _cylinder(0.025, 0.025, h - 0.05),
             _cylinder(r, h - 0.05, h)]
    ring = trimesh.creation.annulus(r_min=0.14, r_max=0.16, height=0.02,
                                    transform=trimesh.transformations.translation_matrix([0, 0, h * 0.4]))
    parts.append(ring)
    for a in (0, np.pi / 2, np.pi, 3 * np.pi / 2):  # spokes from the ring to the pole
        spoke = _box([0.13, 0.015, 0.015], [0.085, 0, h * 0.4])
        spoke.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
        parts.append(spoke)
    return Model("stool", parts)


def armchair(rng: np.random.Generator, seats: int = 1) -> Model:
    """An upholstered armchair (``seats`` 1) or sofa: base, seat cushions, back cushions, two arms."""
    seat_w = rng.uniform(0.50, 0.60) * seats
    depth, base_h = rng.uniform(0.75, 0.9), rng.uniform(0.18, 0.25)
    arm_w, arm_h = rng.uniform(0.10, 0.20), rng.uniform(0.55, 0.65)
    cushion_t, back_t = rng.uniform(0.12, 0.18), rng.uniform(0.15, 0.22)
    back_h = rng.uniform(0.75, 0.9)
    parts = [_box([seat_w, depth, base_h], [0, 0, base_h / 2])]
    for sx in (-1, 1):
        parts.append(_box([arm_w, depth, arm_h], [sx * (seat_w + arm_w) / 2, 0, arm_h / 2]))
    parts.append(_box([seat_w, back_t, back_h - base_h], [0, -depth / 2 + back_t / 2, (base_h + back_h) / 2]))
    w = seat_w / seats
    for k in range(seats):
        x = -seat_w / 2 + w * (k + 0.5)
        parts.append(_box([w - 0.01, depth - back_t - 0.02, cushion_t],
                          [x, back_t / 2 + 0.005, base_h + cushion_t / 2]))
        back_cushion = back_h - base_h - cushion_t - 0.1
        parts.append(_box([w - 0.02, 0.12, back_cushion],
                          [x, -depth / 2 + back_t + 0.06, base_h + cushion_t + back_cushion / 2]))
    return Model("sofa" if seats > 1 else "armchair", parts)


def sofa(rng: np.random.Generator) -> Model:
    return armchair(rng, seats=int(rng.integers(2, 4)))


def bench(rng: np.random.Generator) -> Model:
    """A long slab seat on two panel legs joined by a stretcher."""
    length, depth = rng.uniform(1.0, 1.6), rng.uniform(0.30, 0.40)
    h, t = rng.uniform(0.42, 0.48), 0.04
    inset = rng.uniform(0.08, 0.15)
    parts = [_box([length, depth, t], [0, 0, h - t / 2])]
    for sx in (-1, 1):
        parts.append(_box([0.04, depth * 0.85, h - t], [sx * (length / 2 - inset), 0, (h - t) / 2]))
    parts.append(_box([length - 2 * inset - 0.04, 0.04, 0.06], [0, 0, 0.15]))
    return Model("bench", parts)


def desk(rng: np.random.Generator) -> Model:
    """A desk: top, a drawer pedestal with drawer fronts and handles on one side, a panel leg on the other."""
    length, width = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.8)
    height, top = rng.uniform(0.72, 0.76), 0.03
    ped_w = rng.uniform(0.38, 0.45)
    parts = [_box([length, width, top], [0, 0, height - top / 2])]
    side = 1 if rng.random() < 0.5 else -1
    x_ped = side * (length / 2 - ped_w / 2 - 0.01)
    parts.append(_box([ped_w, width - 0.06, height - top], [x_ped, -0.01, (height - top) / 2]))
    n_drawers = int(rng.integers(2, 4))
    front_h = (height - top - 0.04) / n_drawers
    for k in range(n_drawers):
        z = 0.02 + front_h * (k + 0.5)
        parts.append(_box([ped_w - 0.02, 0.015, front_h - 0.01], [x_ped, width / 2 - 0.04 + 0.0075, z]))
        parts.append(_box([0.10, 0.015, 0.015], [x_ped, width / 2 - 0.04 + 0.0225, z]))
    parts.append(_box([0.03, width - 0.06, height - top], [-side * (length / 2 - 0.03), -0.01, (height - top) / 2]))
    modesty_panel = [-side * 0.05 * length, -width / 2 + 0.05, height - top - 0.15]
    parts.append(_box([length - ped_w - 0.1, 0.02, 0.3], modesty_panel))
    return Model("desk", parts, can_hold_items=True)


def monitor(rng: np.random.Generator) -> Model:
    """A flat screen on a stand: foot plate, neck and a thin panel facing +Y."""
    w, h = rng.uniform(0.45, 0.65), rng.uniform(0.28, 0.40)
    neck_h = rng.uniform(0.08, 0.14)
    parts = [_box([0.22, 0.16, 0.015], [0, 0, 0.0075]),
             _box([0.05, 0.03, neck_h + 0.05], [0, -0.03, 0.015 + (neck_h + 0.05) / 2]),
             _box([w, 0.025, h], [0, -0.005, 0.015 + neck_h + h / 2])]
    return Model("monitor", parts)


def keyboard(rng: np.random.Generator) -> Model:
    """A keyboard: a low slab with a raised key block."""
    w, d = rng.uniform(0.38, 0.46), rng.uniform(0.13, 0.16)
    return Model("keyboard", [_box([w, d, 0.015], [0, 0, 0.0075]), _box([w - 0.03, d - 0.03, 0.012], [0, 0, 0.021])])


def plant(rng: np.random.Generator, on_table: bool = False) -> Model:
    """A pot with a clump of leafy blobs on short stems."""
    scale = 0.4 if on_table else 1.0
    r, h = rng.uniform(0.12, 0.18) * scale, rng.uniform(0.2, 0.3) * scale
    parts = [_frustum(r * 0.8, r, 0.0, h)]
    for _ in range(int(rng.integers(3, 6))):
        top = np.r_[rng.normal(0, r * 0.6, 2), h + rng.uniform(0.15, 0.45) * scale]
        parts.append(_cylinder(0.008 * max(scale, 0.6), h - 0.02, top[2], tuple(top[:2] * 0.3), sections=8))
        blob = trimesh.creation.icosphere(subdivisions=1, radius=rng.uniform(0.08, 0.14) * scale)
        blob.apply_scale([1.0, rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.8)])
        blob.apply_translation(np.r_[top[:2] * 0.3, top[2]])
        parts.append(blob)
    return Model("plant", parts)


def bag(rng: np.random.Generator) -> Model:
    """A soft bag on the floor: a rounded body with a carry handle arching over it."""
    w, d, h = rng.uniform(0.3, 0.45), rng.uniform(0.15, 0.25), rng.uniform(0.25, 0.4)
    body = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    body.apply_scale([w, d, h])
    body.apply_translation([0, 0, h / 2])
    parts = [body]
    for sx in (-1, 1):
        parts.append(_box([0.02, 0.02, 0.14], [sx * w * 0.22, 0, h * 0.95 + 0.05]))
    parts.append(_box([w * 0.44 + 0.02, 0.02, 0.02], [0, 0, h * 0.95 + 0.12]))
    return Model("bag", parts)


def pc_tower(rng: np.random.Generator) -> Model:
    """A desktop computer case on four low feet, its front (+Y) with a drive bay and a power button."""
    w, d, h = rng.uniform(0.17, 0.22), rng.uniform(0.38, 0.48), rng.uniform(0.36, 0.46)
    foot = 0.015
    parts = [_box([0.03, 0.04, foot], [sx * (w / 2 - 0.025), sy * (d / 2 - 0.04), foot / 2])
             for sx in (-1, 1) for sy in (-1, 1)]
    parts.append(_box([w, d, h - foot], [0, 0, foot + (h - foot) / 2]))
    parts.append(_box([w * 0.7, 0.01, 0.04], [0, d / 2 + 0.005, h * 0.8]))
    parts.append(_cylinder(0.012, 0.0, 0.01, sections=12))
    parts[-1].apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    parts[-1].apply_translation([0, d / 2, h * 0.65])
    return Model("pc_tower", parts)


def waste_bin(rng: np.random.Generator) -> Model:
    """A waste-paper bin: a slightly flared round tub with a rim."""
    r, h = rng.uniform(0.11, 0.16), rng.uniform(0.26, 0.38)
    return Model("bin", [_frustum(r * 0.8, r, 0.0, h - 0.02), _cylinder(r + 0.008, h - 0.02, h)])


def floor_lamp_arc(rng: np.random.Generator) -> Model:
    """A reading lamp: heavy disc, a thin stem, a thin arm reaching out, a small shade at its end."""
    stem_h = rng.uniform(1.2, 1.5)
    reach = rng.uniform(0.25, 0.4)
    parts = [_cylinder(rng.uniform(0.12, 0.15), 0.0, 0.03), _cylinder(0.01, 0.03, stem_h, sections=10),
             _box([reach, 0.018, 0.018], [reach / 2, 0, stem_h]),
             _frustum(0.07, 0.11, stem_h - 0.18, stem_h + 0.01)]
    parts[-1].apply_translation([reach, 0, 0])
    return Model("lamp", parts)


_SHAPENET = "shapenet_furniture_scan2cad/03001627/{}/models/model_normalized.obj"
SHAPENET_CHAIRS = {
    "shapenet_chair_a": _SHAPENET.format("bdc892547cceb2ef34dedfee80b7006"),
    "shapenet_chair_b": _SHAPENET.format("b4371c352f96c4d5a6fee8e2140acec9"),
    "shapenet_chair_c": _SHAPENET.format("2c03bcb2a133ce28bb6caad47eee6580"),
    "shapenet_chair_d": _SHAPENET.format("235c8ef29ef5fc5bafd49046c1129780"),
}
"""Multi-part ShapeNet chairs in ``../shared/data/object_meshes`` (hundreds of separate pieces each)."""


def shapenet_chair(rng: np.random.Generator, root: Path, name: str) -> Model | None:
    """A ShapeNet chair scaled to 0.8–0.95 m tall, or None when ``root`` does not hold it."""
    path = root / SHAPENET_CHAIRS[name]
    if not path.is_file():
        return None
    if path not in _REAL_CACHE:
        _REAL_CACHE[path] = _load_real(path, "y")
    mesh = _REAL_CACHE[path].copy()
    mesh.apply_scale(rng.uniform(0.80, 0.95) / mesh.extents[2])
    return Model("chair", [mesh], source=SHAPENET_CHAIRS[name])


def shelf_items(rng: np.random.Generator, shelf_model: Model) -> list[tuple[Model, np.ndarray]]:
    """Items standing on a shelf's boards: (model, xyz of its bottom centre in the shelf's frame)."""
    lo, hi = shelf_model.mesh.bounds
    boards = sorted({round(float(p.bounds[1][2]), 4) for p in shelf_model.parts
                     if p.extents[2] < 0.03 and p.extents[0] > 0.3})
    out = []
    gap = np.diff(boards + [hi[2] + 0.3])
    max_items = int(rng.integers(1, 5))
    for z, room in zip(boards, gap, strict=True):
        if room < 0.2 or rng.random() < 0.35:
            continue
        x = lo[0] + 0.1
        while x < hi[0] - 0.15 and len(out) < max_items:
            item = box(rng, small=True) if rng.random() < 0.7 else mug(rng)
            ext = item.extents
            if ext[2] > room - 0.03 or x + ext[0] > hi[0] - 0.04:
                break
            out.append((item, np.array([x + ext[0] / 2, (lo[1] + hi[1]) / 2 + 0.01, z])))
            x += ext[0] + rng.uniform(0.04, 0.15)
    return out
