"""Seen vs guessed: which parts of each finished mesh a camera actually observed.

A vertex is *observed* when some frame has it in view, facing the camera (not at a grazing angle),
within the baking depth tolerance (``MeshingConfig.depth_tolerance`` + ``depth_tolerance_rel`` × depth)
of the depth that frame measured there; everything else was completed (guessed). The result travels as
the GLB vertex attribute ``_OBSERVED`` and the object's ``observed_share`` in scene.json (DESIGN.md), so
artists and robots can tell measured surface from invented surface.
"""

import numpy as np

from backend.capture.observations import DepthMargin, count_visibility
from backend.capture.types import Capture
from backend.meshing.config import MeshingConfig

FACING_COS_MIN = 0.2
"""A frame sees a vertex only if the vertex normal is within ~78 degrees of the direction to the camera: at
grazing angles depth says little, and the rim where an object meets the floor matches the floor's depth."""


def observed_vertices(capture: Capture, vertices: list[np.ndarray], normals: list[np.ndarray],
                      poses: list[np.ndarray], config: MeshingConfig | None = None) -> list[np.ndarray]:
    """Per mesh, (V,) float32: 1.0 where a frame saw the vertex, 0.0 where it was completed.

    ``vertices`` and ``normals`` are in each mesh's object frame; ``poses`` are object-to-world.
    All meshes are tested together, one pass over the frames.
    """
    cfg = config or MeshingConfig()
    if not vertices:
        return []
    world = np.concatenate([v @ T[:3, :3].T + T[:3, 3] for v, T in zip(vertices, poses)]).astype(np.float32)
    world_n = np.concatenate([n @ T[:3, :3].T for n, T in zip(normals, poses)]).astype(np.float32)
    margin = DepthMargin(base=cfg.depth_tolerance, per_m=cfg.depth_tolerance_rel, per_m2=0.0)
    # One native pass over every vertex and frame: seen where some frame it faces has it on its surface.
    seen = count_visibility(capture, world, margin, normals=world_n, min_facing_cos=FACING_COS_MIN).surface > 0
    splits = np.cumsum([len(v) for v in vertices])[:-1]
    return [s.astype(np.float32) for s in np.split(seen, splits)]


def observed_share(vertices: np.ndarray, faces: np.ndarray, observed: np.ndarray) -> float:
    """Share (0–1) of the surface area that was observed: each face weighted by its area and the mean
    of its corners' ``observed``."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    total = float(area.sum())
    if total <= 0:
        return 0.0
    return float((area * np.asarray(observed, np.float64)[f].mean(axis=1)).sum() / total)
