"""Turn an untextured mesh into an ``ObjectAsset``: box-projected UVs and small flat textures.

For assets that do not come out of the reconstruction (ground-truth meshes, test scenes,
placeholders), so they can go through the same export path.
"""

import numpy as np
import trimesh

from backend.geometry import OBB
from backend.meshing.types import ObjectAsset


def box_projected_uvs(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split vertices per face and project each face onto the box side its normal faces most.

    Returns (vertices (3F, 3), faces (F, 3), uvs (3F, 2) in [0, 1])."""
    vertices = mesh.vertices[mesh.faces].reshape(-1, 3)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    axis = np.repeat(np.abs(mesh.face_normals).argmax(axis=1), 3)
    lo, hi = mesh.bounds
    unit = (vertices - lo) / np.maximum(hi - lo, 1e-9)
    other_axes = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    uvs = np.take_along_axis(unit, other_axes, axis=1)
    uvs[:, 1] = 1.0 - uvs[:, 1]  # glTF: v grows downwards
    return vertices.astype(np.float32), faces.astype(np.int32), uvs.astype(np.float32)


def asset_from_mesh(mesh: trimesh.Trimesh, pose: np.ndarray, asset_id: str, *, kind: str = "object",
                    color=(180, 140, 100), roughness: float = 0.7, metallic: float = 0.0,
                    texture_size: int = 16, name: str = "", confidence: float = 1.0) -> ObjectAsset:
    """``mesh`` is in the object frame (origin at the bottom centre, +Z up); ``pose`` places it.

    The base colour is ``color`` with a faint checker, so texture orientation stays visible."""
    vertices, faces, uvs = box_projected_uvs(mesh)
    rows, cols = np.indices((texture_size, texture_size))
    shade = np.where((rows // 4 + cols // 4) % 2 == 0, 1.0, 0.85)
    base_color = np.clip(np.asarray(color, dtype=np.float64) * shade[..., None], 0, 255).astype(np.uint8)
    metallic_roughness = np.zeros((texture_size, texture_size, 3), dtype=np.uint8)
    metallic_roughness[..., 1] = round(roughness * 255)
    metallic_roughness[..., 2] = round(metallic * 255)
    pose = np.asarray(pose, dtype=np.float64)
    lo, hi = mesh.bounds
    obb = OBB(pose[:3, :3] @ ((lo + hi) / 2) + pose[:3, 3], pose[:3, :3], hi - lo)
    return ObjectAsset(id=asset_id, kind=kind, vertices=vertices, faces=faces, uvs=uvs, base_color=base_color,
                       metallic_roughness=metallic_roughness, pose=pose, obb=obb, confidence=confidence, name=name)
