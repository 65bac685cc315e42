"""Surface metrics between a reconstructed and a ground-truth mesh (world space, metres)."""

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree


@dataclass
class SurfaceMetrics:
    chamfer_cm: float
    """Mean of the two directions' mean nearest-surface distance, in centimetres."""
    f1_2cm: float
    f1_5cm: float
    normal_consistency: float
    """Mean |cos| between each sample's normal and its nearest neighbour's, both directions."""


def _samples(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    points, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals[face])


def _f1(d_pred: np.ndarray, d_gt: np.ndarray, tau: float) -> float:
    precision = float(np.mean(d_pred < tau))
    recall = float(np.mean(d_gt < tau))
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def surface_metrics(pred: trimesh.Trimesh, gt: trimesh.Trimesh, n_samples: int = 20000,
                    seed: int = 0) -> SurfaceMetrics:
    p, pn = _samples(pred, n_samples, seed)
    g, gn = _samples(gt, n_samples, seed + 1)
    d_pred, i_pred = cKDTree(g).query(p, workers=-1)
    d_gt, i_gt = cKDTree(p).query(g, workers=-1)
    nc = 0.5 * (np.abs(np.einsum("ij,ij->i", pn, gn[i_pred])).mean()
                + np.abs(np.einsum("ij,ij->i", gn, pn[i_gt])).mean())
    return SurfaceMetrics(chamfer_cm=float(50.0 * (d_pred.mean() + d_gt.mean())),
                          f1_2cm=_f1(d_pred, d_gt, 0.02), f1_5cm=_f1(d_pred, d_gt, 0.05),
                          normal_consistency=float(nc))


def split_chamfer(pred: trimesh.Trimesh, observed: np.ndarray, gt: trimesh.Trimesh, n_samples: int = 20000,
                  seed: int = 0) -> tuple[float, float]:
    """Chamfer (cm) of the observed and of the completed (guessed) part of ``pred``.

    ``observed`` is ``pred``'s per-vertex flag (the GLB's ``_OBSERVED``); a surface sample belongs to the
    observed part when its face's corners are mostly observed. Each ground-truth sample goes with the
    part of its nearest predicted sample, so both directions of each Chamfer stay within one part. NaN
    for a part with no samples.
    """
    points, face = trimesh.sample.sample_surface(pred, n_samples, seed=seed)
    seen = np.asarray(observed, np.float64)[np.asarray(pred.faces)[face]].mean(axis=1) >= 0.5
    g, _ = _samples(gt, n_samples, seed + 1)
    d_pred, _ = cKDTree(g).query(points, workers=-1)
    d_gt, nearest = cKDTree(points).query(g, workers=-1)
    out = []
    for part in (seen, ~seen):
        gt_part = part[nearest]
        if not part.any() or not gt_part.any():
            out.append(float("nan"))
            continue
        out.append(float(50.0 * (d_pred[part].mean() + d_gt[gt_part].mean())))
    return out[0], out[1]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two uint8 colour arrays of the same shape."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))
