"""Procedural materials: flat colours and solid (3D) textures — stripes, checker, blocky noise.

A texture is a function of the surface point in the object's own frame, so it sticks to the
object from every view. The Cycles script builds the same patterns from shader nodes.
"""

from dataclasses import asdict, dataclass

import numpy as np

PATTERNS = ("flat", "stripes", "checker", "noise")


@dataclass
class Material:
    """A PBR material with an optional two-colour procedural pattern."""

    base_color: tuple[float, float, float]
    """sRGB in [0, 1]."""
    roughness: float = 0.6
    metallic: float = 0.0
    pattern: str = "flat"
    """One of ``PATTERNS``."""
    second_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """sRGB colour mixed in by the pattern."""
    scale: float = 0.1
    """Pattern period in metres."""
    name: str = "material"

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def _hash3(cells: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer 3D cell."""
    c = cells.astype(np.int64)
    h = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float64) / 65536.0


def pattern_weight(material: Material, local_points: np.ndarray) -> np.ndarray:
    """How much of ``second_color`` each point shows, in [0, 1]."""
    p = local_points / material.scale
    if material.pattern == "flat":
        return np.zeros(len(p))
    if material.pattern == "stripes":
        return (np.floor(p[:, 0] + 1e-6) % 2).astype(np.float64)
    if material.pattern == "checker":
        return (np.floor(p + 1e-6).sum(axis=1) % 2).astype(np.float64)
    if material.pattern == "noise":
        return _hash3(np.floor(p + 1e-6))
    raise ValueError(f"unknown pattern {material.pattern!r}")


def albedo(material: Material, local_points: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB albedo in [0, 1] at points given in the object frame."""
    w = pattern_weight(material, local_points)[:, None]
    return (1 - w) * np.asarray(material.base_color) + w * np.asarray(material.second_color)


# Palettes in sRGB: what rooms and furniture tend to look like.
WOODS = [(0.55, 0.38, 0.22), (0.70, 0.52, 0.33), (0.40, 0.26, 0.15), (0.80, 0.66, 0.47)]
PAINTS = [(0.85, 0.84, 0.80), (0.75, 0.78, 0.80), (0.86, 0.80, 0.70), (0.65, 0.70, 0.62), (0.90, 0.90, 0.92)]
FABRICS = [(0.60, 0.15, 0.12), (0.15, 0.30, 0.55), (0.20, 0.45, 0.30), (0.85, 0.65, 0.20), (0.35, 0.35, 0.38),
           (0.55, 0.25, 0.50), (0.10, 0.55, 0.60)]
METALS = [(0.75, 0.75, 0.77), (0.30, 0.30, 0.32), (0.80, 0.65, 0.35)]


def _pick(rng: np.random.Generator, palette) -> tuple[float, float, float]:
    c = np.asarray(palette[int(rng.integers(len(palette)))]) * rng.uniform(0.9, 1.1)
    return tuple(float(x) for x in np.clip(c, 0, 1))


def _darker(c, f: float) -> tuple[float, float, float]:
    return tuple(float(x * f) for x in c)


def random_object_material(rng: np.random.Generator, category: str) -> Material:
    """A plausible material for a furniture category: textured about half the time."""
    kind = rng.random()
    if category in ("table", "shelf", "cabinet") and kind < 0.6:
        base = _pick(rng, WOODS)
        return Material(base, roughness=float(rng.uniform(0.4, 0.7)), pattern="stripes",
                        second_color=_darker(base, 0.75), scale=float(rng.uniform(0.02, 0.05)), name="wood")
    if category == "lamp" and kind < 0.5:
        return Material(_pick(rng, METALS), roughness=float(rng.uniform(0.2, 0.4)), metallic=1.0, name="metal")
    base = _pick(rng, FABRICS if category in ("chair", "toy", "mug", "bottle") else FABRICS + PAINTS)
    pattern = PATTERNS[int(rng.integers(len(PATTERNS)))]
    second = _pick(rng, PAINTS) if rng.random() < 0.5 else _darker(base, 0.55)
    return Material(base, roughness=float(rng.uniform(0.3, 0.9)), pattern=pattern, second_color=second,
                    scale=float(rng.uniform(0.03, 0.12)), name="painted" if pattern == "flat" else pattern)


def random_room_materials(rng: np.random.Generator) -> dict[str, Material]:
    floor_base = _pick(rng, WOODS + [(0.5, 0.5, 0.5), (0.7, 0.68, 0.62)])
    floor = Material(floor_base, roughness=0.5, pattern=("checker", "stripes", "noise")[int(rng.integers(3))],
                     second_color=_darker(floor_base, 0.7), scale=float(rng.uniform(0.15, 0.4)), name="floor")
    wall_base = _pick(rng, PAINTS)
    wall = Material(wall_base, roughness=0.9, pattern="noise" if rng.random() < 0.5 else "flat",
                    second_color=_darker(wall_base, 0.9), scale=0.5, name="wall")
    ceiling = Material((0.92, 0.92, 0.92), roughness=0.9, name="ceiling")
    return {"floor": floor, "wall": wall, "ceiling": ceiling}
