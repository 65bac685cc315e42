"""A finished object: textured triangle mesh in its own object frame, ready to export."""

from dataclasses import dataclass, field

import numpy as np

from backend.geometry import OBB


@dataclass
class ObjectAsset:
    id: str
    """``obj_000``, ... or ``background``."""
    kind: str
    """``object`` or ``background``."""
    vertices: np.ndarray
    """(V, 3) float32 in the object frame (origin bottom centre, +Z up), metres."""
    faces: np.ndarray
    """(F, 3) int32, counter-clockwise seen from outside."""
    uvs: np.ndarray
    """(V, 2) float32 texture coordinates in [0, 1], glTF convention: (0, 0) is the top-left
    texel, v grows downwards (texel row = v × T). Blender's importer flips v."""
    base_color: np.ndarray
    """(T, T, 3) uint8 sRGB base-colour texture; row 0 is the top of the image."""
    metallic_roughness: np.ndarray
    """(T, T, 3) uint8 linear texture, glTF layout: G = roughness, B = metallic."""
    pose: np.ndarray
    """(4, 4) object-to-world."""
    obb: OBB
    normals: np.ndarray | None = None
    """(V, 3) float32 unit normals of the closed surface (smooth across UV seams); None: from faces."""
    confidence: float = 1.0
    name: str = ""
    observed: np.ndarray | None = None
    """(V,) float32: 1 where a camera saw the surface within the depth tolerance, 0 where it was completed
    (backend.meshing.observed); exported as the GLB attribute ``_OBSERVED``."""
    extras: dict = field(default_factory=dict)
