"""Rigid-body settings for exported objects: mass from mesh volume × an effective density.

Reconstructed meshes are solid: a chair or a sofa comes back as a closed volume, its seat
and the space under it often filled by amodal completion, while the real thing is mostly
air (frames, cushions, hollow carcasses). So the densities here are *effective* densities
of the solid envelope, not material densities, and they fall with size: small things
(books, vases, boxes; solid-ish, 300–1000 kg/m³) keep a high one, furniture-sized envelopes
(chairs, side tables) a medium one, and large ones (sofas, beds, wardrobes) a low one.
With the defaults a 0.45 × 0.45 × 0.9 m chair envelope weighs ~27 kg and a 2 × 0.9 × 0.8 m
sofa ~115 kg: heavier than real, but with realistic ratios, which is what keeps stacks
and contacts stable in a rigid-body solver.
"""

import numpy as np
import trimesh

from backend.export.config import PhysicsConfig
from backend.export.manifest import Physics


def welded_mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """The closed surface of a mesh: vertices at one position (split at UV seams) welded together,
    in the order of their positions, so that a mesh and its unwrapped copy weld to the same mesh
    (settling samples it, and the physics plan is made before unwrapping)."""
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=True)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    order = np.lexsort(np.asarray(mesh.vertices).T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return trimesh.Trimesh(np.asarray(mesh.vertices)[order], rank[np.asarray(mesh.faces)], process=False)


def solid_volume(mesh: trimesh.Trimesh) -> float:
    """Enclosed volume in m³ of a welded mesh; one that is not watertight falls back to its convex
    hull's volume."""
    if mesh.is_watertight and mesh.volume > 0:
        return float(mesh.volume)
    return float(mesh.convex_hull.volume)


def object_physics(mesh: trimesh.Trimesh, box_extents: np.ndarray, config: PhysicsConfig) -> Physics:
    """Dynamic rigid body of a welded mesh, with a convex-hull collision shape and mass = volume ×
    class density."""
    density = config.density_for(float(np.prod(box_extents)))
    mass = max(solid_volume(mesh) * density, config.min_mass_kg)
    return Physics(dynamic=True, mass_kg=float(mass), density_kg_m3=float(density), friction=config.friction,
                   restitution=config.restitution, collision="convex_hull")


def background_physics(config: PhysicsConfig) -> Physics:
    """Static, collides with its exact (concave) mesh."""
    return Physics(dynamic=False, mass_kg=0.0, density_kg_m3=0.0, friction=config.friction,
                   restitution=config.restitution, collision="mesh")
