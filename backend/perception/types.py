"""What perception produces: one background instance plus object instances."""

from dataclasses import dataclass, field

import numpy as np

from backend.geometry import OBB


@dataclass
class Instance:
    id: str
    """``obj_000``, ``obj_001``, ... or ``background``."""
    kind: str
    """``object`` or ``background``."""
    score: float
    """Validity in [0, 1]; higher is more likely a real object (used to rank for AP)."""
    obb: OBB
    """Gravity-aligned box; for objects it reaches down to the support surface."""
    point_indices: np.ndarray
    """Indices into :attr:`Instances.points` of the points that belong to this instance."""
    support: str | None = None
    """Id of what it rests on (``background`` for the floor, or another object's id)."""


@dataclass
class Instances:
    """All instances of a scene, with the fused point cloud their masks index."""

    points: np.ndarray
    """(N, 3) float world positions of the fused cloud."""
    colors: np.ndarray
    """(N, 3) float in [0, 1], sRGB."""
    normals: np.ndarray
    """(N, 3) unit normals."""
    instances: list[Instance] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def objects(self) -> list[Instance]:
        return [i for i in self.instances if i.kind == "object"]

    @property
    def background(self) -> Instance | None:
        return next((i for i in self.instances if i.kind == "background"), None)
