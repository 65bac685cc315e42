"""Fast exact rendering with Open3D's RaycastingScene: z-depth, instance ids and a shaded colour.

Colour is the procedural albedo at the hit point (in the hit object's own frame) times simple
Lambert shading from the room's point light plus ambient light; no shadows or bounces. That is
enough for colour-based segmentation and texture baking to have something real to work with.
"""

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from backend.eval.synth.scene import Scene
from backend.eval.synth.textures import Material, albedo

BACKGROUND_VALUE = 1
"""Instance value of the room structure (floor, walls, ceiling); object k is k + 2, 0 = nothing."""
AMBIENT = 0.35


@dataclass
class _Geometry:
    instance_value: int
    material: Material
    world_to_local: np.ndarray


@dataclass
class RenderedFrame:
    rgb: np.ndarray
    """(H, W, 3) uint8 sRGB."""
    depth: np.ndarray
    """(H, W) float32 metric z-depth, 0 where the ray hit nothing."""
    instances: np.ndarray
    """(H, W) uint16: 0 nothing, 1 background structure, k + 2 object k."""
    normals: np.ndarray
    """(H, W, 3) float32 world normals facing the camera (0 where nothing was hit)."""


def _to_tensor_mesh(vertices: np.ndarray, faces: np.ndarray) -> o3d.t.geometry.TriangleMesh:
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32))
    return mesh


def camera_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H·W, 3) per-pixel ray directions in the camera frame, with z = 1."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1).reshape(-1, 3)


def pixel_rays(K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
               cam_rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel world ray origins and directions (H·W, 3) whose camera-z component is 1.

    With such directions the ray parameter of a hit *is* its z-depth.
    """
    cam = camera_rays(K, width, height) if cam_rays is None else cam_rays
    dirs = cam @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    return origins, dirs


class RaycastRenderer:
    """Holds one scene's geometry for casting many frames."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.raycaster = o3d.t.geometry.RaycastingScene()
        self.geometries: list[_Geometry] = []
        self._rays_key, self._cam_rays = None, None
        for name, slab in scene.room.structure().items():
            self._add(slab.vertices, slab.faces, _Geometry(BACKGROUND_VALUE, scene.room.material_of(name), np.eye(4)))
        for k, obj in enumerate(scene.objects):
            mesh = obj.world_mesh()
            self._add(mesh.vertices, mesh.faces, _Geometry(k + 2, obj.material, np.linalg.inv(obj.pose)))

    def _add(self, vertices, faces, geometry: _Geometry) -> None:
        gid = self.raycaster.add_triangles(_to_tensor_mesh(vertices, faces))
        assert gid == len(self.geometries)
        self.geometries.append(geometry)

    def render(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int) -> RenderedFrame:
        key = (width, height, *np.asarray(K).ravel().tolist())
        if self._rays_key != key:
            self._rays_key, self._cam_rays = key, camera_rays(K, width, height)
        origins, dirs = pixel_rays(K, T_world_cam, width, height, self._cam_rays)
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], axis=1).astype(np.float32))
        hit = self.raycaster.cast_rays(rays)
        t = hit["t_hit"].numpy().astype(np.float64)
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        normals = hit["primitive_normals"].numpy().astype(np.float64)
        valid = np.isfinite(t)
        depth = np.where(valid, t, 0.0)

        instance_of = np.array([g.instance_value for g in self.geometries], dtype=np.uint16)
        instances = np.zeros(len(t), dtype=np.uint16)
        instances[valid] = instance_of[gid[valid]]

        points = origins + dirs * depth[:, None]
        flip = np.einsum("ij,ij->i", normals, dirs) > 0
        normals[flip] *= -1
        color = np.zeros((len(t), 3))
        for g_index in np.unique(gid[valid]):
            sel = np.nonzero(valid & (gid == g_index))[0]
            geom = self.geometries[g_index]
            local = points[sel] @ geom.world_to_local[:3, :3].T + geom.world_to_local[:3, 3]
            color[sel] = albedo(geom.material, local)
        to_light = self.scene.light - points
        dist = np.linalg.norm(to_light, axis=1, keepdims=True)
        lambert = np.clip(np.einsum("ij,ij->i", normals, to_light / np.maximum(dist, 1e-9)), 0, 1)
        falloff = 1.0 / (1.0 + 0.08 * dist[:, 0] ** 2)
        shade = AMBIENT + (1 - AMBIENT) * lambert * falloff
        linear = (color ** 2.2) * shade[:, None]
        srgb = np.where(valid[:, None], np.clip(linear, 0, 1) ** (1 / 2.2), 0.0)
        shape = (height, width)
        return RenderedFrame(
            rgb=np.round(srgb * 255).astype(np.uint8).reshape(*shape, 3),
            depth=depth.astype(np.float32).reshape(shape),
            instances=instances.reshape(shape),
            normals=np.where(valid[:, None], normals, 0.0).astype(np.float32).reshape(*shape, 3),
        )
