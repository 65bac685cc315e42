"""Settings of the geometric perception engine (every field in metres unless it says otherwise)."""

from dataclasses import dataclass
from typing import Literal

from backend.settings import bounded


@dataclass
class PerceptionConfig:
    """Which perception engine runs, and how the weight-free one fuses, splits and boxes a capture."""

    engine: Literal["auto", "geometric", "ground_truth", "learned"] = "auto"
    """auto follows the job's engine; ground_truth reads a benchmark capture's gt/ folder instead of
    perceiving (isolates reconstruction from perception)."""
    voxel_size: float = bounded(0.02, 0.002, 0.5)
    """Edge of the voxels the frames are fused into; sets the resolution of every later step."""
    pixel_stride: int | None = bounded(None, 1)
    """Use every n-th pixel of each frame in both directions when fusing; None picks n so that
    about ``fused_columns`` columns are used (2 at 320×240, 4 at 640×480)."""
    fused_columns: int = bounded(160, 8)
    """With ``pixel_stride`` None: how many pixel columns of each frame are fused."""
    min_views: int = bounded(2, 1)
    """A voxel seen by fewer distinct frames than this is floating noise (multi-view consistency)."""
    plane_distance: float = bounded(0.025, 0.001, 0.5)
    """Points this close to a structural plane belong to the background."""
    plane_min_area: float = bounded(0.5, 0.0, 1000.0)
    """Planes with less than this area (m²) of inliers are never structure."""
    wall_min_area: float = bounded(3.0, 0.0, 1000.0)
    """A vertical plane this large (m²) spanning floor to top is a wall even with points behind it."""
    plane_max_planes: int = bounded(12, 0, 100)
    """Stop the plane search after this many planes."""
    structure_outside_fraction: float = bounded(0.03, 0.0, 1.0)
    """A wall/floor/ceiling has at most this fraction of all points beyond it."""
    neighbour_radius_voxels: float = bounded(2.5, 1.0, 20.0)
    """Points closer than this many voxels are neighbours in the segmentation graph."""
    normal_neighbours: int = bounded(12, 3, 200)
    """Points each normal is fitted over (PCA of the nearest neighbours)."""
    concavity_cut: float = bounded(0.3, 0.0, 2.0)
    """Cut a graph edge when the surfaces meet concavely by more than this (0 flat, 1.4 right angle)."""
    color_cut: float = bounded(2.0, 0.0, 2.0)
    """Cut a graph edge when the two points' colours differ by more than this (RGB distance, at most
    √3); off by default because checker, stripe and wood textures would shatter objects."""
    min_segment_points: int = bounded(25, 1, 100000)
    """Segments smaller than this join their largest touching neighbour, or are dropped when floating."""
    min_object_points: int = bounded(40, 1)
    """Final instances with fewer points than this are dropped."""
    wall_fixture_depth: float = bounded(0.12, 0.0, 1.0)
    """What stands out less than this from a wall over all its extent (window frames, curtains,
    radiators, pictures) is structure."""
    support_tolerance: float = bounded(0.05, 0.0, 1.0)
    """An object rests on a surface when its bottom is within this of the surface's top."""
    thin_part: float = bounded(0.12, 0.0, 2.0)
    """Legs and chair backs: parts whose footprint is narrower than this may join what they hold up."""
    min_surface_area: float = bounded(0.08, 0.0, 100.0)
    """Upward-facing surfaces at least this large (m²) can hold items (table tops, box lids)."""
    base_height: float = bounded(0.07, 0.0, 1.0)
    """A part on the floor lower than this is the base of what stands on it (plinth, lamp foot)."""
    noise_adaptive: bool = True
    """Widen normal fits and raise the crease threshold when the floor shows the depth is noisy."""
    noisy_above: float = bounded(0.004, 0.0, 1.0)
    """Floor spread (m) above which a capture counts as noisy."""
    noisy_concavity_cut: float = bounded(0.6, 0.0, 2.0)
    """The crease threshold used on noisy captures."""
    max_hidden_gap: float = bounded(0.3, 0.0, 2.0)
    """A piece floating this close above another one's footprint, touching nothing, is held up by it
    through a part no camera saw (an office chair's gas lift under its seat)."""
    fragment_score: float = bounded(0.5, 0.0, 1.0)
    """Score factor for an object resting inside the box of what holds it (a cushion on a sofa, an
    item on a shelf): it may be a piece of its holder."""
    min_score: float = bounded(0.4, 0.0, 1.0)
    """Objects scored below this are left out of the scene (their points belong to nothing); the
    default, chosen on the benchmark's dev split, keeps precision about 0.85 or better there.
    0 keeps every instance."""
    nms_iou: float = bounded(0.5, 0.0, 1.0)
    """Of two boxes overlapping by more than this 3D IoU, the lower-scored one is dropped."""
    box_trim_quantile: float = bounded(0.01, 0.0, 0.49)
    """Footprint and height extents use this quantile from each end, so stray points do not inflate boxes."""
