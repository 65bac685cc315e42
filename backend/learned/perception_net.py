"""The instance network: per-point features of the fused cloud → K object queries.

Point encoder: an input MLP over (xyz, colour, normal) and ``encoder_layers`` neighbourhood
layers (each point max-pools an MLP of its k nearest neighbours' features and offsets, with a
residual). Decoder: a DETR-style transformer decoder with K learned queries, self-attention
between queries and cross-attention to the point tokens. Each query predicts validity, the
box centre (per-axis bins over the room), yaw (bins over [0, π)) and size (per-axis log bins),
each bin with a residual, and a mask logit per point (query embedding · point embedding).
Training matches queries to ground-truth objects with the Hungarian algorithm.
"""

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from backend.learned.config import PerceptionNetConfig

FEATURES = 9
"""Per-point input channels: xyz (scaled by 1/4 m), sRGB colour, unit normal."""


def mlp(*widths: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


def knn(xyz: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) indices of each point's k nearest neighbours (itself included)."""
    d = torch.cdist(xyz, xyz)
    return d.topk(min(k, xyz.shape[1]), dim=-1, largest=False).indices


class NeighbourhoodLayer(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.edge = mlp(width + 3, width, width)
        self.norm = nn.LayerNorm(width)

    def forward(self, h: torch.Tensor, xyz: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
        B, N, k = nbr.shape
        flat = nbr.reshape(B, N * k, 1)
        hn = torch.gather(h, 1, flat.expand(-1, -1, h.shape[-1])).reshape(B, N, k, -1)
        offset = torch.gather(xyz, 1, flat.expand(-1, -1, 3)).reshape(B, N, k, 3) - xyz[:, :, None]
        pooled = self.edge(torch.cat([hn, offset * 4.0], dim=-1)).max(dim=2).values
        return self.norm(h + pooled)


class PerceptionNet(nn.Module):
    def __init__(self, config: PerceptionNetConfig):
        super().__init__()
        self.config = c = config
        w = c.width
        self.input = mlp(FEATURES, w, w)
        self.layers = nn.ModuleList(NeighbourhoodLayer(w) for _ in range(c.encoder_layers))
        self.position = mlp(3, w, w)
        self.queries = nn.Parameter(torch.randn(c.queries, w) * 0.1)
        layer = nn.TransformerDecoderLayer(w, c.heads, 2 * w, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, c.decoder_layers)
        self.validity = nn.Linear(w, 1)
        self.center = nn.Linear(w, 3 * c.position_bins * 2)
        self.yaw = nn.Linear(w, c.yaw_bins * 2)
        self.size = nn.Linear(w, 3 * c.size_bins * 2)
        self.mask_query = mlp(w, w, w)
        self.mask_point = nn.Linear(w, w)

    def forward(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        """``features`` (B, N, 9) → validity (B, K), bins and residuals, masks (B, K, N) logits."""
        c = self.config
        xyz = features[..., :3]
        nbr = knn(xyz, c.neighbours)
        h = self.input(features)
        for layer in self.layers:
            h = layer(h, xyz, nbr)
        memory = h + self.position(xyz)
        q = self.decoder(self.queries.expand(features.shape[0], -1, -1), memory)
        B, K, _ = q.shape
        center = self.center(q).reshape(B, K, 3, c.position_bins, 2)
        yaw = self.yaw(q).reshape(B, K, c.yaw_bins, 2)
        size = self.size(q).reshape(B, K, 3, c.size_bins, 2)
        masks = torch.einsum("bkc,bnc->bkn", self.mask_query(q), self.mask_point(h)) / math.sqrt(q.shape[-1])
        return {"validity": self.validity(q)[..., 0], "center_logits": center[..., 0],
                "center_residual": center[..., 1], "yaw_logits": yaw[..., 0], "yaw_residual": yaw[..., 1],
                "size_logits": size[..., 0], "size_residual": size[..., 1], "masks": masks}


# --------------------------------------------------------------------------- box <-> bins


class BoxBins:
    """Encodes boxes (centre, yaw, extents) as bin indices + residuals (in bin widths) and back."""

    def __init__(self, c: PerceptionNetConfig):
        half = c.room_extent / 2
        self.lo = np.array([-half, -half, 0.0])
        self.center_width = np.array([2 * half, 2 * half, half]) / c.position_bins
        self.yaw_width = math.pi / c.yaw_bins
        self.log_lo = math.log(c.min_size)
        self.size_width = (math.log(c.max_size) - self.log_lo) / c.size_bins
        self.c = c

    @staticmethod
    def _split(value: np.ndarray, lo, width, n: int) -> tuple[np.ndarray, np.ndarray]:
        x = (np.asarray(value) - lo) / width
        index = np.clip(np.floor(x), 0, n - 1).astype(np.int64)
        return index, (x - index - 0.5).astype(np.float32)

    def encode(self, center: np.ndarray, yaw: np.ndarray, extents: np.ndarray) -> dict[str, np.ndarray]:
        """(M, 3), (M,), (M, 3) → bin indices and residuals."""
        ci, cr = self._split(center, self.lo, self.center_width, self.c.position_bins)
        yi, yr = self._split(np.mod(yaw, math.pi), 0.0, self.yaw_width, self.c.yaw_bins)
        si, sr = self._split(np.log(np.clip(extents, self.c.min_size, self.c.max_size)), self.log_lo,
                             self.size_width, self.c.size_bins)
        return {"center_bin": ci, "center_res": cr, "yaw_bin": yi, "yaw_res": yr, "size_bin": si, "size_res": sr}

    def decode(self, out: dict[str, torch.Tensor]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per query of one scene (unbatched outputs, K leading): centres (K, 3), yaws (K,), extents (K, 3)."""
        def pick(logits, residual):
            index = logits.argmax(-1, keepdim=True)
            return (index[..., 0].float() + 0.5 + residual.gather(-1, index)[..., 0]).cpu().numpy()

        center = self.lo + pick(out["center_logits"], out["center_residual"]) * self.center_width
        yaw = pick(out["yaw_logits"], out["yaw_residual"]) * self.yaw_width
        size = np.exp(self.log_lo + pick(out["size_logits"], out["size_residual"]) * self.size_width)
        return center, yaw, size


def expected_center(out: dict[str, torch.Tensor], bins: BoxBins) -> torch.Tensor:
    """(B, K, 3) soft (expected) box centre of each query, in metres, for the matching cost."""
    p = out["center_logits"].softmax(-1)
    n = p.shape[-1]
    centres = torch.arange(n, dtype=p.dtype, device=p.device) + 0.5
    lo = torch.as_tensor(bins.lo, dtype=p.dtype, device=p.device)
    width = torch.as_tensor(bins.center_width, dtype=p.dtype, device=p.device)
    return lo + (p * centres).sum(-1) * width


# --------------------------------------------------------------------------- training loss


def _dice(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Pairwise dice loss (P, N) × (G, N) → (P, G)."""
    p = logits.sigmoid()
    inter = p @ target.T
    return 1 - (2 * inter + 1) / (p.sum(-1)[:, None] + target.sum(-1)[None] + 1)


def hungarian_loss(out: dict[str, torch.Tensor], targets: list[dict], bins: BoxBins) -> dict[str, torch.Tensor]:
    """DETR set loss: queries matched to ground-truth objects (Hungarian), then per-part losses.

    ``targets[b]``: ``masks`` (G, N) float, ``center`` (G, 3), and :meth:`BoxBins.encode` arrays.
    """
    from scipy.optimize import linear_sum_assignment

    centre_soft = expected_center(out, bins)
    losses = {k: out["validity"].new_zeros(()) for k in ("validity", "center", "yaw", "size", "mask")}
    n_matched = 0
    for b, t in enumerate(targets):
        valid_target = torch.zeros_like(out["validity"][b])
        G = len(t["masks"])
        if G:
            masks = t["masks"]
            with torch.no_grad():
                logits = out["masks"][b]
                bce = (F.binary_cross_entropy_with_logits(logits[:, None].expand(-1, G, -1),
                                                          masks[None].expand(logits.shape[0], -1, -1),
                                                          reduction="none").mean(-1))
                cost = (bce + _dice(logits, masks) - out["validity"][b].sigmoid()[:, None]
                        + torch.cdist(centre_soft[b], t["center"]))
            qi, gi = linear_sum_assignment(cost.float().cpu().numpy())
            qi, gi = torch.as_tensor(qi), torch.as_tensor(gi)
            valid_target[qi] = 1.0
            n_matched += len(qi)

            def bin_loss(logits, residual, bin_idx, res, gi=gi):
                bin_idx, res = bin_idx[gi], res[gi]
                ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), bin_idx.reshape(-1), reduction="sum")
                at = residual.gather(-1, bin_idx[..., None])[..., 0]
                return ce + F.smooth_l1_loss(at, res, reduction="sum", beta=0.1)

            losses["center"] = losses["center"] + bin_loss(out["center_logits"][b, qi], out["center_residual"][b, qi],
                                                           t["center_bin"], t["center_res"])
            losses["yaw"] = losses["yaw"] + bin_loss(out["yaw_logits"][b, qi], out["yaw_residual"][b, qi],
                                                     t["yaw_bin"], t["yaw_res"])
            losses["size"] = losses["size"] + bin_loss(out["size_logits"][b, qi], out["size_residual"][b, qi],
                                                       t["size_bin"], t["size_res"])
            m_logits, m_target = out["masks"][b, qi], masks[gi]
            losses["mask"] = losses["mask"] + (F.binary_cross_entropy_with_logits(m_logits, m_target, reduction="none")
                                               .mean(-1).sum() + _dice(m_logits, m_target).diagonal().sum())
        losses["validity"] = losses["validity"] + F.binary_cross_entropy_with_logits(out["validity"][b], valid_target)
    norm = max(n_matched, 1)
    for k in ("center", "yaw", "size", "mask"):
        losses[k] = losses[k] / norm
    losses["validity"] = losses["validity"] / len(targets)
    losses["total"] = losses["validity"] + losses["center"] + 0.5 * losses["yaw"] + losses["size"] + 2 * losses["mask"]
    return losses
