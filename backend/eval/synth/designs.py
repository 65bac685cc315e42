"""The benchmark's furniture designs and their dev / test split.

Perception is tuned on the **dev** split and reported on the **test** split, which holds
designs the dev split never shows (an open-back spindle chair, bar stools, benches, two of
the ShapeNet chairs, an arc lamp) besides the shared ones. Rooms of the two splits come from
disjoint seeds: ``SPLITS[name].seeds``. A learned engine trains on dev rooms only.

``python -m backend.eval.synth --split test --seed 1003 ...`` writes one test room;
``generate_scene(..., split=None)`` takes the split the seed belongs to.
"""

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.eval.synth import furniture
from backend.eval.synth.furniture import Model


@dataclass(frozen=True)
class Design:
    """One kind of object the generator can place."""

    name: str
    make: Callable[[np.random.Generator, Path | None], Model | None]
    """Builds one random instance; None when it needs ``object_meshes`` and they are absent."""
    place: str
    """``floor``, ``table`` (items on tables, box lids and shelves) or ``desk`` (monitors, keyboards)."""
    weight: float
    """Relative frequency among the designs of the same ``place`` and split."""
    split: str = "both"
    """``dev``, ``test`` or ``both``."""
    seat: bool = False
    """Chairs, stools, armchairs, sofas and benches: what gets pushed against tables."""
    tuck: str = ""
    """How it goes under a table, desk or bench top: ``pushed_in`` (a seat facing a table or desk, its back
    stopping at the edge), ``under`` (a small floor object anywhere under the top) or ``""`` (never)."""


def _procedural(maker, **kwargs):
    return lambda rng, root: maker(rng, **kwargs)


def _shapenet(name: str):
    return lambda rng, root: furniture.shapenet_chair(rng, root, name) if root is not None else None


def _real_item(rng, root):
    return furniture.real_mesh(rng, root, on_table=True) if root is not None else None


DESIGNS: dict[str, Design] = {d.name: d for d in [
    # Seats: 12 designs, 5 only in test.
    Design("chair", _procedural(furniture.chair), "floor", 0.10, "both", seat=True, tuck="pushed_in"),
    Design("swivel_chair", _procedural(furniture.swivel_chair), "floor", 0.08, "both", seat=True,
           tuck="pushed_in"),
    Design("stool", _procedural(furniture.stool), "floor", 0.05, "dev", seat=True, tuck="under"),
    Design("armchair", _procedural(furniture.armchair), "floor", 0.05, "both", seat=True),
    Design("sofa", _procedural(furniture.sofa), "floor", 0.04, "both", seat=True),
    Design("shapenet_chair_a", _shapenet("shapenet_chair_a"), "floor", 0.05, "dev", seat=True, tuck="pushed_in"),
    Design("shapenet_chair_b", _shapenet("shapenet_chair_b"), "floor", 0.05, "dev", seat=True, tuck="pushed_in"),
    Design("spindle_chair", _procedural(furniture.spindle_chair), "floor", 0.05, "test", seat=True,
           tuck="pushed_in"),
    Design("bar_stool", _procedural(furniture.bar_stool), "floor", 0.05, "test", seat=True, tuck="under"),
    Design("bench", _procedural(furniture.bench), "floor", 0.04, "test", seat=True, tuck="pushed_in"),
    Design("shapenet_chair_c", _shapenet("shapenet_chair_c"), "floor", 0.05, "test", seat=True, tuck="pushed_in"),
    Design("shapenet_chair_d", _shapenet("shapenet_chair_d"), "floor", 0.05, "test", seat=True, tuck="pushed_in"),
    # Tables, storage and clutter on the floor.
    Design("table", _procedural(furniture.table), "floor", 0.12),
    Design("coffee_table", _procedural(furniture.coffee_table), "floor", 0.05),
    Design("desk", _procedural(furniture.desk), "floor", 0.08),
    Design("cabinet", _procedural(furniture.cabinet), "floor", 0.08),
    Design("shelf", _procedural(furniture.shelf), "floor", 0.07),
    Design("box", _procedural(furniture.box), "floor", 0.12, tuck="under"),
    Design("lamp", _procedural(furniture.lamp), "floor", 0.04, "dev"),
    Design("arc_lamp", _procedural(furniture.floor_lamp_arc), "floor", 0.04, "test"),
    Design("plant", _procedural(furniture.plant), "floor", 0.04),
    Design("bag", _procedural(furniture.bag), "floor", 0.04, tuck="under"),
    Design("pc_tower", _procedural(furniture.pc_tower), "floor", 0.04, tuck="under"),
    Design("waste_bin", _procedural(furniture.waste_bin), "floor", 0.04, tuck="under"),
    # Items on tables, box lids and shelf boards.
    Design("small_box", _procedural(furniture.box, small=True), "table", 0.3),
    Design("mug", _procedural(furniture.mug), "table", 0.25),
    Design("table_lamp", _procedural(furniture.lamp, on_table=True), "table", 0.15),
    Design("potted_plant", _procedural(furniture.plant, on_table=True), "table", 0.1),
    Design("real_item", _real_item, "table", 0.2),
    # What stands on desks.
    Design("monitor", _procedural(furniture.monitor), "desk", 0.5),
    Design("keyboard", _procedural(furniture.keyboard), "desk", 0.5),
]}
"""Every design by name."""


@dataclass(frozen=True)
class Split:
    designs: tuple[str, ...]
    seeds: range
    """Room seeds of this split; no seed belongs to two splits."""


SPLITS: dict[str, Split] = {
    "dev": Split(tuple(n for n, d in DESIGNS.items() if d.split in ("dev", "both")), range(0, 1000)),
    "test": Split(tuple(n for n, d in DESIGNS.items() if d.split in ("test", "both")), range(1000, 2000)),
}
"""The dev split (tune and train on it) and the test split (report it, never tune on it)."""


def design_split(name: str) -> str:
    """``dev``, ``test`` or ``both``: which split shows design ``name``."""
    return DESIGNS[name].split


def split_of_seed(seed: int) -> str:
    """The split whose rooms seed ``seed`` makes."""
    for name, split in SPLITS.items():
        if seed in split.seeds:
            return name
    raise ValueError(f"seed {seed} is in no split: dev seeds are {SPLITS['dev'].seeds}, test {SPLITS['test'].seeds}")


def pick(rng: np.random.Generator, split: str, place: str, root: Path | None, seats_only: bool = False,
         tuck: str = "") -> Model:
    """A random model of the split's designs for ``place``; designs whose meshes are absent are skipped.

    ``seats_only`` keeps the seats; ``tuck`` (``pushed_in``/``under``) only what goes under a top that way."""
    names = [n for n in SPLITS[split].designs if DESIGNS[n].place == place and (DESIGNS[n].seat or not seats_only)
             and (not tuck or DESIGNS[n].tuck == tuck)]
    weights = np.array([DESIGNS[n].weight for n in names])
    for _ in range(20):
        name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        model = DESIGNS[name].make(rng, root)
        if model is not None:
            return model
    return furniture.box(rng)
