"""What reconstruction produces for meshing: packed voxel fields of many objects at once.

Both engines return :class:`ObjectFields`. Each object has its own dense grid in its object
frame (origin at the bottom centre of its box, +Z up), all grids packed one after another, so
meshing and baking treat a whole scene in one call.
"""

from dataclasses import dataclass

import numpy as np

from backend.geometry import OBB

ATTRIBUTES = ("r", "g", "b", "roughness", "metallic")
"""Channels of :attr:`ObjectFields.attributes`: base colour (sRGB, 0–1), roughness, metallic."""


@dataclass
class ObjectFields:
    """Signed-distance and PBR attribute grids for a batch of objects (and the background)."""

    ids: list[str]
    kinds: list[str]
    """``object`` or ``background`` per entry."""
    names: list[str]
    poses: np.ndarray
    """(B, 4, 4) object-to-world."""
    obbs: list[OBB]
    confidences: np.ndarray
    """(B,) perception score."""
    dims: np.ndarray
    """(B, 3) int32 grid size (X, Y, Z) per object."""
    origin: np.ndarray
    """(B, 3) float32 object-frame position of sample (0, 0, 0)."""
    voxel_size: np.ndarray
    """(B,) float32 metres between samples."""
    offsets: np.ndarray
    """(B + 1,) int64 start of each object's samples in ``sdf`` / ``attributes``."""
    sdf: np.ndarray
    """(sum X·Y·Z,) float32 signed distance in metres, negative inside, C-order per object."""
    attributes: np.ndarray
    """(sum X·Y·Z, 5) float32 :data:`ATTRIBUTES` at each sample."""

    def __len__(self) -> int:
        return len(self.ids)

    def grid(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Object ``b``'s (X, Y, Z) SDF grid and (X, Y, Z, 5) attribute grid (views)."""
        s = slice(self.offsets[b], self.offsets[b + 1])
        shape = tuple(int(d) for d in self.dims[b])
        return self.sdf[s].reshape(shape), self.attributes[s].reshape(shape + (len(ATTRIBUTES),))

    def sample_positions(self, b: int) -> np.ndarray:
        """(X·Y·Z, 3) float32 object-frame positions of object ``b``'s samples, C-order."""
        axes = [self.origin[b, a] + np.arange(self.dims[b, a], dtype=np.float32) * self.voxel_size[b]
                for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
