"""``python -m backend eval capture --capture DIR``: how long reading and fusing a capture takes.

Prints seconds to parse and decode the frames, then to fuse them into the coloured point cloud
the later stages use (at perception's settings and at full resolution), next to the baseline a
user would write by hand with Open3D in the same process: ``PointCloud.create_from_rgbd_image``
per frame, concatenated, then ``voxel_down_sample``.
"""

import argparse
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--capture", required=True, help="any supported capture folder")
    p.add_argument("--max-frames", type=int, help="frames to use, spread evenly (default all)")
    p.add_argument("--repeat", type=int, default=2, help="best of this many runs per figure")


def _best(fn, repeat: int, *args) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t)
    return best, out


def open3d_fusion(capture, voxel_size: float, stride: int):
    """The hand-written Open3D baseline: per-frame point clouds, merged, voxel-downsampled."""
    import numpy as np
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for f in capture.frames:
        depth = np.ascontiguousarray(f.depth[::stride, ::stride])
        rgb = np.ascontiguousarray(f.rgb[::stride, ::stride])
        K = f.K / np.array([[stride], [stride], [1]])
        intr = o3d.camera.PinholeCameraIntrinsic(depth.shape[1], depth.shape[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(rgb), o3d.geometry.Image(depth), depth_scale=1.0, depth_trunc=100.0,
            convert_rgb_to_intensity=False)
        merged += o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr, np.linalg.inv(f.T_world_cam))
    down = merged.voxel_down_sample(voxel_size)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel_size, max_nn=16))
    return down


def run(args: argparse.Namespace) -> int:
    from backend.capture import read_capture
    from backend.capture.observations import fuse_point_cloud
    from backend.capture.types import CaptureConfig

    read_s, capture = _best(lambda: read_capture(args.capture, CaptureConfig(max_frames=args.max_frames)), 1)
    f = capture.frames[0]
    print(f"{args.capture}: {len(capture.frames)} frames {f.width}x{f.height}; read + validate + level "
          f"{read_s:.2f} s ({1000 * read_s / len(capture.frames):.1f} ms/frame)")
    print(f"{'fusion':<34}{'ours s':>10}{'Open3D s':>10}{'ratio':>8}{'points':>10}")
    for voxel, stride in ((0.02, 2), (0.01, 1)):
        ours_s, cloud = _best(fuse_point_cloud, args.repeat, capture, voxel, stride)
        base_s, _ = _best(open3d_fusion, args.repeat, capture, voxel, stride)
        label = f"voxel {voxel * 100:.0f} cm, every {stride}. pixel"
        print(f"{label:<34}{ours_s:>10.2f}{base_s:>10.2f}{base_s / ours_s:>7.1f}x{len(cloud):>10}")
    return 0
