"""Observation utilities the later stages share: back-projection, fused clouds, visibility, TSDF."""

import numpy as np

from backend.capture.types import Frame


def backproject(frame: Frame, stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points of a frame's valid depth pixels.

    Returns ``(points (N, 3) float64 world, colors (N, 3) float32 in [0, 1], pixels (N, 2)
    int32 (u, v))`` for every ``stride``-th pixel with depth > 0.
    """
    if frame.depth is None or frame.K is None or frame.T_world_cam is None:
        raise ValueError(f"{frame.name}: back-projection needs depth, K and a pose")
    depth = frame.depth[::stride, ::stride]
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    u = u * stride
    v = v * stride
    K = frame.K
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    cam = np.stack([x, y, z], axis=1)
    T = frame.T_world_cam
    points = cam @ T[:3, :3].T + T[:3, 3]
    colors = frame.rgb[v, u].astype(np.float32) / 255.0
    return points, colors, np.stack([u, v], axis=1).astype(np.int32)
