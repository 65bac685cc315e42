"""Settings of the export stage: what the scene folder holds, and the rigid-body physics it records."""

from dataclasses import dataclass
from typing import Literal

from backend.settings import bounded


@dataclass
class ExportConfig:
    """What the scene folder holds besides scene.json and one GLB per object."""

    settle: bool = True
    """Rest every object on its support and separate interpenetrations before writing."""
    scene_glb: bool = True
    """Also write scene.glb, every object assembled in world space."""
    usd: Literal["none", "usdc", "usdz"] = "none"
    """Also write the scene as one USD stage with UsdPhysics rigid bodies: scene.usdc with its textures in
    textures/, or one packed scene.usdz (the same as ``python -m backend export usd``)."""


@dataclass
class PhysicsConfig:
    """The physics block of scene.json: mass from mesh volume × an effective density by size class."""

    small_max_m3: float = bounded(0.02, 0.0)
    """Box volume below which an object is "small" (a shoebox is ~0.01 m³)."""
    medium_max_m3: float = bounded(0.3, 0.0)
    """Box volume below which an object is "medium" (a chair's box is ~0.2 m³)."""
    density_small_kg_m3: float = bounded(400.0, 0.0)
    """Effective density of small objects' solid meshes."""
    density_medium_kg_m3: float = bounded(150.0, 0.0)
    """Effective density of medium (chair-sized) objects' solid meshes."""
    density_large_kg_m3: float = bounded(80.0, 0.0)
    """Effective density of large (sofa-, bed-sized) objects' solid meshes."""
    min_mass_kg: float = bounded(0.05, 0.0)
    """Floor on any mass, so slivers do not become weightless in the solver."""
    friction: float = bounded(0.6, 0.0)
    """Coulomb friction coefficient (wood or fabric on wood)."""
    restitution: float = bounded(0.1, 0.0, 1.0)
    """Bounciness; furniture barely bounces."""
    decompose_overlapping: bool = True
    """A concave object whose convex hull would reach into a neighbour (a desk with a chair tucked
    under it, a shelf holding items) collides through convex pieces instead of its hull, which a
    solver would push the neighbour out of at the first frame."""
    decomposition: Literal["vhacd", "voxel"] = "vhacd"
    """How those pieces are made: ``vhacd``, V-HACD through pybullet (about 0.7 s an object), or
    ``voxel``, our cuts of the voxelised solid (0.2-0.4 s, pieces hug the surface; on the benchmark
    rooms so far it keeps a few more rigid bodies from staying put, so it is not the default yet)."""
    stand_on_footprint: bool = True
    """An object that would tip over as reconstructed (its centre of mass, with what rests on it,
    outside what touches the floor: a table whose far legs no camera saw) collides through the hull of
    itself and its box's bottom face, so it stands where it was seen standing."""
    glue: bool = True
    """Objects whose collision shapes overlap too deeply to push apart (fragments of one object, an
    item inside a shelf's convex piece), or that would tip off the object they rest on, are held to
    it by a fixed joint (scene.json ``glued_to``; a FIXED rigid-body constraint in Blender) instead of
    being thrown apart by the solver at the first frame."""
    decomposition_resolution: int = bounded(50000, 10000, 2000000)
    """Voxels in each such object's bounding box that the decomposition works on; more is finer and slower."""

    def density_for(self, box_volume_m3: float) -> float:
        if box_volume_m3 < self.small_max_m3:
            return self.density_small_kg_m3
        if box_volume_m3 < self.medium_max_m3:
            return self.density_medium_kg_m3
        return self.density_large_kg_m3
