"""Depth-sensor noise like a Kinect-class RGB-D camera (noisy tier)."""

import cv2
import numpy as np


def depth_sigma(z: np.ndarray) -> np.ndarray:
    """Axial noise standard deviation (m) at depth z (m): grows with z² (Nguyen et al. 2012)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def quantisation_step(z: np.ndarray) -> np.ndarray:
    """Depth step (m) of 1/8-pixel disparity quantisation at depth z, for a ~0.075 m × 580 px stereo pair."""
    return z ** 2 / (8 * 0.075 * 580 / 1.25)


def noisy_depth(depth: np.ndarray, normals: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """Depth with axial noise, disparity quantisation, and holes at edges and grazing angles.

    ``normals`` are the (H, W, 3) world normals of the hit surfaces.
    """
    z = depth.astype(np.float64)
    valid = z > 0
    out = z + rng.normal(size=z.shape) * depth_sigma(z)
    step = quantisation_step(z)
    out = np.where(valid, np.round(out / np.maximum(step, 1e-6)) * step, 0.0)
    # Depth edges (foreground/background jumps): the sensor loses most of these pixels.
    near = cv2.erode(np.where(valid, z, 1e3).astype(np.float32), np.ones((3, 3), np.uint8))
    far = cv2.dilate(z.astype(np.float32), np.ones((3, 3), np.uint8))
    edge = (far - near) > 0.04 * np.maximum(z, 0.5)
    drop = edge & (rng.random(z.shape) < 0.7)
    # Grazing surfaces return little light.
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    view = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(z)], axis=-1)
    view = view @ T_world_cam[:3, :3].T
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    grazing = np.abs(np.sum(normals * view, axis=-1)) < 0.12
    drop |= grazing & (rng.random(z.shape) < 0.6)
    drop |= rng.random(z.shape) < 0.005
    out[drop | ~valid] = 0.0
    return out.astype(np.float32)
