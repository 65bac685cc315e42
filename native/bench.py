"""Benchmark of the native kernels: `build/venv-backend/bin/python native/bench.py`.

Meshing: 16 blob SDFs at 64^3 in one call. Baking: 16 spheres (lat-long UVs, ~8k faces each) at
1024^2 from 60 rendered 320x240 frames in one call. Each with 1 and 2 OpenMP threads.
"""

import time

import fire3d_native as fn
import numpy as np
from scipy.ndimage import gaussian_filter

N_OBJECTS, RES, TEXTURE, N_FRAMES, W, H = 16, 64, 1024, 60, 320, 240
RADIUS = 0.15


def blob_grids():
    rng = np.random.default_rng(0)
    p = np.stack(np.meshgrid(*[np.arange(RES, dtype=np.float32)] * 3, indexing="ij"), -1)
    sphere = np.linalg.norm(p - RES / 2, axis=-1) - RES * 0.35
    return [(sphere + 4 * gaussian_filter(rng.standard_normal((RES,) * 3), 3) * 6).astype(np.float32)
            for _ in range(N_OBJECTS)]


def sphere_mesh(n_lat=64, n_lon=128):
    theta, phi = np.meshgrid(np.linspace(0, np.pi, n_lat + 1), np.linspace(0, 2 * np.pi, n_lon + 1), indexing="ij")
    vertices = RADIUS * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    uvs = np.stack([phi / (2 * np.pi) * 0.98 + 0.01, theta / np.pi * 0.98 + 0.01], -1)
    idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return vertices.reshape(-1, 3).astype(np.float32), faces.astype(np.int32), uvs.reshape(-1, 2).astype(np.float32)


def render(centres, poses, K):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    rgb = np.zeros((len(poses), H, W, 3), np.uint8)
    depth = np.zeros((len(poses), H, W), np.float32)
    for n, pose in enumerate(poses):
        d = rays @ pose[:3, :3].T
        o = pose[:3, 3]
        best = np.full((H, W), np.inf)
        for c in centres:  # 16 analytic spheres per frame
            oc = o - c
            a, b, cc = np.sum(d * d, -1), 2 * d @ oc, oc @ oc - RADIUS**2
            disc = b * b - 4 * a * cc
            t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
            hit = (t > 0) & (t < best)
            p = o + np.where(hit, t, 0)[..., None] * d
            colour = 127 + 100 * np.sin(12 * (p - c))
            rgb[n][hit] = colour[hit].astype(np.uint8)
            best = np.where(hit, t, best)
        depth[n] = np.where(np.isfinite(best), best, 0)
    return rgb, depth


def timed(fn_call, threads):
    """Wall seconds and CPU seconds (all threads) of one call with the given OpenMP thread count."""
    fn.set_num_threads(threads)
    wall, cpu = time.perf_counter(), time.process_time()
    fn_call()
    return time.perf_counter() - wall, time.process_time() - cpu


def report(what, call):
    (w1, c1), (w2, c2) = timed(call, 1), timed(call, 2)
    print(f"{what}: 1 thread {w1:.2f} s (cpu {c1:.2f} s), 2 threads {w2:.2f} s (cpu {c2:.2f} s), "
          f"wall speed-up {w1 / w2:.2f}x")


def main():
    grids = blob_grids()
    origins = np.zeros((N_OBJECTS, 3), np.float32)
    mesh_call = lambda: fn.mesh_sdf(grids, origins, 1.0 / RES, device="cpu")  # noqa: E731
    meshes = mesh_call()
    faces = sum(len(m.faces) for m in meshes)
    report(f"meshing {N_OBJECTS} objects at {RES}^3 ({faces} faces)", mesh_call)

    grid = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 2) * 0.5 - 0.75
    centres = np.concatenate([grid, np.full((N_OBJECTS, 1), RADIUS)], 1)
    K = np.array([[250.0, 0, W / 2], [0, 250.0, H / 2], [0, 0, 1]])
    poses = []
    for a in np.linspace(0, 2 * np.pi, N_FRAMES, endpoint=False):
        eye = np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 1.8])
        fwd = -eye / np.linalg.norm(eye)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([right, np.cross(fwd, right), fwd], 1)
        pose[:3, 3] = eye
        poses.append(pose)
    poses = np.stack(poses)
    rgb, depth = render(centres, poses, K)
    mesh = sphere_mesh()
    object_poses = np.tile(np.eye(4), (N_OBJECTS, 1, 1))
    object_poses[:, :3, 3] = centres
    attrs = np.tile([0.5, 0.5, 0.5, 0.5, 0.0], (len(mesh[0]), 1))
    bake_call = lambda: fn.bake_textures([mesh] * N_OBJECTS, [attrs] * N_OBJECTS, object_poses, TEXTURE, rgb, depth,  # noqa: E731
                                         np.tile(K, (N_FRAMES, 1, 1)), poses, device="cpu")
    textures = bake_call()
    seen = np.mean([np.mean(t.source == 2) for t in textures])
    report(f"baking {N_OBJECTS} objects at {TEXTURE}^2, {N_FRAMES} frames {W}x{H} ({len(mesh[1])} faces each, "
           f"{seen:.0%} texels observed)", bake_call)


if __name__ == "__main__":
    main()
