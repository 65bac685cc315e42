"""The scan-like tier: what a room looks like after an RGB-D scanner fused it into a mesh.

The exact renders get sensor noise (noise.py), are TSDF-fused with Open3D's VoxelBlockGrid at
1.5 cm voxels (the legacy volume is 7× slower here), and the fused mesh, jittered by 2–3 mm, is rendered again from
the same cameras. That gives what real scans (ScanNet, Replica-style meshes) have and exact
renders lack: surface noise, holes where no camera looked, thin legs eroded or thickened, and
objects fused to the floor where they touch it. Ground-truth instance ids are carried over from
the exact geometry: each fused vertex takes the object whose surface is nearest to it.
"""

import numpy as np
import open3d as o3d

from backend.eval.synth.render_raycast import RaycastRenderer, RenderedFrame, _to_tensor_mesh, pixel_rays

VOXEL = 0.015
"""TSDF voxel edge (m): a consumer scanner's 1–1.5 cm."""
SURFACE_JITTER = 0.0025
"""Standard deviation (m) of the per-vertex noise added to the fused surface."""


def fuse(frames, voxel: float = VOXEL, depth_max: float = 6.0) -> o3d.geometry.TriangleMesh:
    """TSDF fusion of posed RGB-D frames into a coloured mesh (truncation 4 voxels)."""
    import open3d.core as o3c

    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=16, block_count=20000)
    for frame in frames:
        K = o3c.Tensor(frame.K, o3c.float64)
        extrinsic = o3c.Tensor(np.linalg.inv(frame.T_world_cam), o3c.float64)
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(frame.depth, dtype=np.float32)))
        colour = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(frame.rgb, dtype=np.float32) / 255))
        blocks = grid.compute_unique_block_coordinates(depth, K, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=4.0)
        grid.integrate(blocks, depth, colour, K, K, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=4.0)
    return grid.extract_triangle_mesh().to_legacy()


def _in_canonical_order(mesh: o3d.geometry.TriangleMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (sorted by position), faces (each starting at its lowest vertex, then sorted) and colours
    of ``mesh``. The voxel grid's parallel hash map lists vertices in a different order on every run,
    and the per-vertex jitter drawn after it would land on other vertices: the same seed gave other
    captures (test scan s1000 scored AP25 0.93 on one and 0.77 on another)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    order = np.lexsort(vertices.T[::-1])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    faces = rank[np.asarray(mesh.triangles, dtype=np.int64)]
    first = np.argmin(faces, axis=1)
    faces = faces[np.arange(len(faces))[:, None], (first[:, None] + np.arange(3)) % 3]  # same winding
    faces = faces[np.lexsort(faces.T[::-1])]
    return vertices[order], faces, np.asarray(mesh.vertex_colors, dtype=np.float64)[order]


def rescan(caster: RaycastRenderer, frames, rng: np.random.Generator) -> list[RenderedFrame]:
    """``frames`` (backend Frames with noisy depth and the exact poses) fused and rendered again."""
    vertices, faces, colours = _in_canonical_order(fuse(frames))
    fused = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    closest = caster.raycaster.compute_closest_points(o3d.core.Tensor(vertices.astype(np.float32)))
    instance_of = np.array([g.instance_value for g in caster.geometries], dtype=np.uint16)
    vertex_instance = instance_of[closest["geometry_ids"].numpy().astype(np.int64)]
    normals = np.asarray(fused.compute_vertex_normals().vertex_normals)
    vertices = vertices + normals * rng.normal(0, SURFACE_JITTER, (len(vertices), 1))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(_to_tensor_mesh(vertices, faces))
    out = []
    for frame in frames:
        h, w = frame.depth.shape
        origins, dirs = pixel_rays(frame.K, frame.T_world_cam, w, h)
        hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([origins, dirs], axis=1).astype(np.float32)))
        t = hit["t_hit"].numpy().astype(np.float64)
        valid = np.isfinite(t)
        prim = np.where(valid, hit["primitive_ids"].numpy().astype(np.int64), 0)
        uv = hit["primitive_uvs"].numpy().astype(np.float64)
        corner = faces[prim]
        bary = np.c_[1 - uv.sum(axis=1), uv]
        rgb = np.einsum("nk,nkc->nc", bary, colours[corner])
        # A face's instance is that of its vertex nearest the hit (faces straddling two objects split).
        instance = vertex_instance[corner[np.arange(len(prim)), np.argmax(bary, axis=1)]]
        normal = hit["primitive_normals"].numpy().astype(np.float64)
        normal[np.einsum("ij,ij->i", normal, dirs) > 0] *= -1
        out.append(RenderedFrame(
            rgb=np.where(valid[:, None], np.round(np.clip(rgb, 0, 1) * 255), 0).astype(np.uint8).reshape(h, w, 3),
            depth=np.where(valid, t, 0.0).astype(np.float32).reshape(h, w),
            instances=np.where(valid, instance, 0).astype(np.uint16).reshape(h, w),
            normals=np.where(valid[:, None], normal, 0.0).astype(np.float32).reshape(h, w, 3)))
    return out
