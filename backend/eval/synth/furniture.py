"""Procedural furniture and real object meshes, built in the object frame (DESIGN.md).

Every model is a list of closed (watertight) parts in its object frame: origin at the bottom
centre of its box, +Z up, resting on z = 0. The GT mesh is the concatenation of the parts,
so each part stays a separate closed component (``trimesh.Trimesh.split`` recovers them).
"""

from collections.abc import Callable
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


# Real meshes in ../shared/data/object_meshes (README.txt there): relative path, category,
# source up axis, size range of the longest side in metres, placed on tables.
REAL_MESHES = [
    ("common3d/cow.obj", "toy", "y", (0.20, 0.32), True),
    ("common3d/spot/spot_triangulated.obj", "toy", "y", (0.18, 0.28), True),
    ("trimesh_models/fuze.obj", "bottle", "z", (0.18, 0.26), True),
    ("shapenet_furniture_scan2cad/03001627/bdc892547cceb2ef34dedfee80b7006/models/model_normalized.obj",
     "chair", "y", (0.80, 0.95), False),
    ("shapenet_furniture_scan2cad/03001627/b4371c352f96c4d5a6fee8e2140acec9/models/model_normalized.obj",
     "chair", "y", (0.80, 0.95), False),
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


FLOOR_MAKERS: dict[str, Callable[[np.random.Generator], Model]] = {
    "table": table, "coffee_table": coffee_table, "chair": chair, "cabinet": cabinet,
    "shelf": shelf, "box": box, "lamp": lamp,
}


def centered(model: Model) -> Model:
    """Shift the parts so the model's bounding box is centred in x/y with its bottom at z = 0."""
    lo, hi = model.mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    parts = [p.copy() for p in model.parts]
    for p in parts:
        p.apply_translation(shift)
    return Model(model.category, parts, model.source, model.can_hold_items)
