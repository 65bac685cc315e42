"""The per-object latent: a small 3D convolutional VAE over a cubic TSDF + PBR voxel field.

An object's field is ``resolution``³ samples in its object frame (:func:`object_grid`), six
channels: the truncated signed distance scaled to [−1, 1], base colour (sRGB), roughness and
metallic. It is encoded into two latents of (resolution/4)³ × C: the *shape* latent (from the
TSDF alone; decodes the TSDF) and the *material* latent (from all channels; decodes PBR given
the shape latent too), so generation can run shape first and material second.
"""

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from backend.learned.config import VAEConfig

PADDING_VOXELS = 2
"""Empty samples between the object's box and its grid's faces, so every surface closes."""
CHANNELS = 6
"""TSDF, r, g, b, roughness, metallic."""


@dataclass
class CubeGrid:
    """One object's cubic grid in its object frame (origin at the box's bottom centre)."""

    origin: np.ndarray
    """(3,) object-frame position of sample (0, 0, 0)."""
    voxel: float
    resolution: int

    @property
    def center(self) -> np.ndarray:
        return self.origin + self.voxel * (self.resolution - 1) / 2

    @property
    def half(self) -> float:
        return self.voxel * (self.resolution - 1) / 2

    def normalise(self, local: np.ndarray) -> np.ndarray:
        """Object-frame points → grid coordinates in [−1, 1]³."""
        return (local - self.center) / self.half

    def positions(self) -> np.ndarray:
        axis = np.arange(self.resolution, dtype=np.float64) * self.voxel
        g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        return g + self.origin


def object_grid(extents: np.ndarray, resolution: int) -> CubeGrid:
    """A cube of ``resolution``³ samples holding the box ``extents`` (object frame) with padding."""
    voxel = float(max(np.max(extents), 1e-3) / (resolution - 1 - 2 * PADDING_VOXELS))
    side = voxel * (resolution - 1)
    origin = np.array([-side / 2, -side / 2, -PADDING_VOXELS * voxel])
    return CubeGrid(origin, voxel, resolution)


def _block(a: int, b: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv3d(a, b, 3, stride, 1), nn.GroupNorm(min(8, b), b), nn.SiLU(),
                         nn.Conv3d(b, b, 3, 1, 1), nn.GroupNorm(min(8, b), b), nn.SiLU())


class Encoder(nn.Module):
    def __init__(self, channels: int, width: int, latent: int):
        super().__init__()
        self.net = nn.Sequential(_block(channels, width), _block(width, 2 * width, 2), _block(2 * width, 4 * width, 2))
        self.out = nn.Conv3d(4 * width, 2 * latent, 1)

    def forward(self, x):
        mean, logvar = self.out(self.net(x)).chunk(2, dim=1)
        return mean, logvar.clamp(-10, 4)


class Decoder(nn.Module):
    def __init__(self, latent: int, width: int, channels: int):
        super().__init__()
        self.net = nn.Sequential(_block(latent, 4 * width), nn.Upsample(scale_factor=2, mode="trilinear"),
                                 _block(4 * width, 2 * width), nn.Upsample(scale_factor=2, mode="trilinear"),
                                 _block(2 * width, width))
        self.out = nn.Conv3d(width, channels, 1)

    def forward(self, z):
        return self.out(self.net(z))


class FieldVAE(nn.Module):
    def __init__(self, config: VAEConfig):
        super().__init__()
        self.config = c = config
        self.shape_encoder = Encoder(1, c.width, c.latent_channels)
        self.material_encoder = Encoder(CHANNELS, c.width, c.latent_channels)
        self.shape_decoder = Decoder(c.latent_channels, c.width, 1)
        self.material_decoder = Decoder(2 * c.latent_channels, c.width, CHANNELS - 1)

    def encode(self, field: torch.Tensor):
        """(B, 6, R, R, R) → (shape mean, logvar), (material mean, logvar), each (B, C, R/4, R/4, R/4)."""
        return self.shape_encoder(field[:, :1]), self.material_encoder(field)

    def decode(self, shape: torch.Tensor, material: torch.Tensor) -> torch.Tensor:
        """Latents → (B, 6, R, R, R): TSDF in [−1, 1] and PBR in [0, 1]."""
        tsdf = torch.tanh(self.shape_decoder(shape))
        pbr = torch.sigmoid(self.material_decoder(torch.cat([shape, material], dim=1)))
        return torch.cat([tsdf, pbr], dim=1)

    def loss(self, field: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        (ms, ls), (mm, lm) = self.encode(field)
        zs = ms + torch.randn(ms.shape, generator=generator, device=ms.device) * (0.5 * ls).exp()
        zm = mm + torch.randn(mm.shape, generator=generator, device=mm.device) * (0.5 * lm).exp()
        recon = self.decode(zs, zm)
        tsdf = field[:, :1]
        near = (tsdf.abs() < 0.99).float()  # within the truncation band: where the surface is
        shape_loss = (F.l1_loss(recon[:, :1], tsdf, reduction="none") * (1 + 4 * near)).mean()
        material_loss = (F.l1_loss(recon[:, 1:], field[:, 1:], reduction="none") * near).sum() / (
            near.sum() * (CHANNELS - 1) + 1)
        kl = sum(-0.5 * (1 + lv - m.pow(2) - lv.exp()).mean() for m, lv in ((ms, ls), (mm, lm)))
        return {"shape": shape_loss, "material": material_loss, "kl": kl,
                "total": shape_loss + material_loss + self.config.kl_weight * kl}
