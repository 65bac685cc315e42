"""Settings of the reconstruction stage: the engine, and the geometric engine's carving and priors."""

from dataclasses import dataclass
from typing import Literal

from backend.settings import bounded


@dataclass
class ReconstructionConfig:
    """Which reconstruction engine runs, and the settings of the geometric (visibility-carving) one."""

    engine: Literal["auto", "geometric", "learned"] = "auto"
    """auto follows the job's engine."""
    resolution: int = bounded(64, 8, 256)
    """Samples along the longest side of each object's grid (other sides keep the voxel size)."""
    min_voxel_size: float = bounded(0.005, 0.0005, 0.5)
    """Metres; small objects get coarser grids than ``resolution`` would give (finer than the
    fused cloud adds samples, not detail)."""
    padding_voxels: int = bounded(2, 0, 32)
    """Empty samples kept around each box so every surface closes inside its grid."""
    depth_margin: float = bounded(0.015, 0.0, 1.0)
    """Metres of depth tolerance before a sample counts as seen through."""
    depth_margin_per_m2: float = bounded(0.004, 0.0, 1.0)
    """Extra tolerance per square metre of depth (sensor noise grows with z²)."""
    free_fraction: float = bounded(0.0, 0.0, 1.0)
    """A sample is empty when more than this share of the frames that saw it looked through it
    (0: any one frame; raise it for captures with badly registered frames)."""
    surface_band_voxels: float = bounded(1.5, 0.1, 10.0)
    """Within this many voxels of an observed point the field is the point-to-plane distance."""
    symmetry_agreement: float = bounded(0.9, 0.0, 1.0)
    """Share of observed points whose mirror image must be uncarved to accept a symmetry plane."""
    base_reach: float = bounded(0.1, 0.0, 1.0)
    """Metres: a part whose lowest seen point is at most this far above the object's base, with
    nothing seen under it, reaches down to the base (unseen leg tips, a box's unseen bottom edge),
    so the object stands on all of its legs."""
    attribute_radius: float = bounded(0.15, 0.0, 10.0)
    """Metres: samples farther than this from every observed point take default attributes (they
    are deep inside or far outside, never on the surface). A constant, so an object's field does
    not depend on which other objects share its batch."""
    default_roughness: float = bounded(0.6, 0.0, 1.0)
    """Roughness given to observed surfaces (no material estimate without a learned model)."""
    default_metallic: float = bounded(0.0, 0.0, 1.0)
    """Metallic given to observed surfaces."""
    frame_stride: int = bounded(1, 1)
    """Use every n-th frame for carving (all frames by default)."""
