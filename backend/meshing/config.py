"""Settings of meshing, decimation, UV unwrapping and texture baking."""

from dataclasses import dataclass
from typing import Literal

from backend.settings import bounded


@dataclass
class MeshingConfig:
    """How meshes are simplified, unwrapped and textured."""

    max_faces: int = bounded(5000, 100, 1_000_000)
    """Face budget per object after decimation."""
    background_max_faces: int = bounded(20000, 100, 1_000_000)
    """Face budget of the room shell."""
    texture_size: Literal[512, 1024, 2048] = 1024
    """Atlas edge in texels of every object's textures (the largest, with ``texture_fit`` ``capture``)."""
    background_texture_size: Literal[512, 1024, 2048, 4096] = 1024
    """Atlas edge of the room shell (the largest, with ``texture_fit`` ``capture``). It covers far more
    surface than any object, so it is the one texture a few-object room's bake time grows with: 1024
    bakes in a third of 2048's time, with texels about twice as coarse as the frames' finest (plank
    seams and small wall details show softer); 2048 or 4096 for close-up renders of the room."""
    texture_fit: Literal["capture", "fixed"] = "capture"
    """``capture``: each atlas is the smallest power of two (128 texels or more, up to its
    ``texture_size``) whose texels are no larger than the finest pixel footprint the frames give the
    object, and its charts keep that texel size, since finer texels hold no more detail (the rest of
    the atlas is left empty: nothing to bake); ``fixed``: every atlas at its ``texture_size``, filled."""
    uv_method: Literal["box", "xatlas"] = "box"
    """``box`` (our axis-projected charts, milliseconds) or ``xatlas`` (seconds per object)."""
    uv_padding: int = bounded(3, 0, 64)
    """Texels between charts."""
    depth_tolerance: float = bounded(0.02, 0.0, 1.0)
    """Metres a texel may differ from a frame's depth and still count as seen by it."""
    depth_tolerance_rel: float = bounded(0.01, 0.0, 1.0)
    """Extra tolerance per metre of depth."""
    max_views: int = bounded(16, 0)
    """Frames each object's texture is baked from: those that see it largest from well-spread
    directions (0 = every frame that sees it; slower, rarely better)."""
