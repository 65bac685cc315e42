"""Point-cloud-conditioned rectified flow in the per-object latents, shape first, then material.

The condition is each object's observed points in its grid coordinates ([−1, 1]³; colour and
normal too), *packed*: one (M, 9) array for all objects of a batch with a batch-index column,
so objects with different point counts share one call. A PointNet encodes every point; its
features are averaged into the latent grid's cells (a spatial condition volume) and max-pooled
per object (a global code that modulates every block). Stage 1 generates the shape latent from
noise; stage 2 the material latent, given the shape latent. Training drops the condition for a
share of examples so sampling can use classifier-free guidance; sampling takes a few Euler steps
of the straight-path (rectified) flow from noise at t = 0 to data at t = 1.

Each object's starting noise is drawn from its own generator (seed, object key), so an object
comes out the same whether it is sampled alone or in a batch of many.
"""

import math

import torch
from torch import nn
from torch.nn import functional as F

from backend.learned.config import FlowConfig

CONDITION_FEATURES = 9
"""Grid-coordinate xyz, sRGB colour, unit normal."""


class ConditionEncoder(nn.Module):
    def __init__(self, width: int, cells: int):
        super().__init__()
        self.cells = cells
        self.point = nn.Sequential(nn.Linear(CONDITION_FEATURES, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                   nn.Linear(width, width))

    def forward(self, points: torch.Tensor, batch: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Packed ``points`` (M, 9), ``batch`` (M,) in [0, n) → volume (n, W, L, L, L), global (n, W)."""
        L = self.cells
        f = self.point(points)
        W = f.shape[1]
        cell = ((points[:, :3] + 1) / 2 * L).floor().long().clamp(0, L - 1)
        flat = ((batch * L + cell[:, 0]) * L + cell[:, 1]) * L + cell[:, 2]
        total = f.new_zeros(n * L ** 3, W).index_add_(0, flat, f)
        count = f.new_zeros(n * L ** 3, 1).index_add_(0, flat, torch.ones_like(f[:, :1]))
        volume = (total / count.clamp(min=1)).reshape(n, L, L, L, W).permute(0, 4, 1, 2, 3)
        occupied = (count > 0).float().reshape(n, L, L, L, 1).permute(0, 4, 1, 2, 3)
        pooled = f.new_full((n, W), -1e4).scatter_reduce(0, batch[:, None].expand(-1, W), f, "amax")
        return torch.cat([volume, occupied], dim=1), torch.where(pooled > -1e4, pooled, torch.zeros_like(pooled))


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device, dtype=t.dtype) / half)
    angles = t[:, None] * 100.0 * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=1)


class FiLMBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm1, self.norm2 = nn.GroupNorm(8, width), nn.GroupNorm(8, width)
        self.conv1, self.conv2 = nn.Conv3d(width, width, 3, 1, 1), nn.Conv3d(width, width, 3, 1, 1)
        self.film = nn.Linear(width, 2 * width)

    def forward(self, x, emb):
        scale, shift = self.film(emb)[:, :, None, None, None].chunk(2, dim=1)
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.norm2(h) * (1 + scale) + shift
        return x + self.conv2(F.silu(h))


class VelocityNet(nn.Module):
    """v(x_t, t | condition volume, global code, [shape latent])."""

    def __init__(self, latent: int, extra: int, config: FlowConfig):
        super().__init__()
        w = config.width
        self.inp = nn.Conv3d(latent + extra + config.condition_width + 1, w, 3, 1, 1)
        self.emb = nn.Sequential(nn.Linear(w + config.condition_width, w), nn.SiLU(), nn.Linear(w, w))
        self.blocks = nn.ModuleList(FiLMBlock(w) for _ in range(config.blocks))
        self.out = nn.Conv3d(w, latent, 3, 1, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.width = w

    def forward(self, x, t, volume, code, extra=None):
        inputs = [x, volume] + ([extra] if extra is not None else [])
        h = self.inp(torch.cat(inputs, dim=1))
        emb = self.emb(torch.cat([time_embedding(t, self.width), code], dim=1))
        for block in self.blocks:
            h = block(h, emb)
        return self.out(F.silu(h))


class CascadedFlow(nn.Module):
    def __init__(self, config: FlowConfig, latent_channels: int, latent_cells: int):
        super().__init__()
        self.config = config
        self.latent_channels, self.latent_cells = latent_channels, latent_cells
        self.condition = ConditionEncoder(config.condition_width, latent_cells)
        self.shape = VelocityNet(latent_channels, 0, config)
        self.material = VelocityNet(latent_channels, latent_channels, config)
        self.register_buffer("shape_scale", torch.ones(()))
        self.register_buffer("material_scale", torch.ones(()))

    def loss(self, shape: torch.Tensor, material: torch.Tensor, points: torch.Tensor, batch: torch.Tensor,
             generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Rectified-flow loss of both stages for VAE latents ``shape`` / ``material`` (B, C, L, L, L)."""
        n = shape.shape[0]
        volume, code = self.condition(points, batch, n)
        keep = (torch.rand(n, generator=generator, device=shape.device) >= self.config.condition_dropout).float()
        volume, code = volume * keep[:, None, None, None, None], code * keep[:, None]
        losses = {}
        xs, xm = shape / self.shape_scale, material / self.material_scale
        for name, x1, net, extra in (("shape", xs, self.shape, None), ("material", xm, self.material, xs)):
            x0 = torch.randn(x1.shape, generator=generator, device=x1.device)
            t = torch.rand(n, generator=generator, device=x1.device)
            xt = (1 - t)[:, None, None, None, None] * x0 + t[:, None, None, None, None] * x1
            losses[name] = F.mse_loss(net(xt, t, volume, code, extra), x1 - x0)
        losses["total"] = losses["shape"] + losses["material"]
        return losses

    @torch.no_grad()
    def sample(self, points: torch.Tensor, batch: torch.Tensor, keys: list[int], steps: int, guidance: float,
               seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Shape and material latents (n, C, L, L, L) for ``len(keys)`` objects of one packed batch."""
        n, C, L = len(keys), self.latent_channels, self.latent_cells
        device = points.device
        volume, code = self.condition(points, batch, n)
        volume2, code2 = torch.cat([volume, torch.zeros_like(volume)]), torch.cat([code, torch.zeros_like(code)])

        def noise(stage: int) -> torch.Tensor:
            gens = [torch.Generator().manual_seed((seed * 1_000_003 + key) * 2 + stage) for key in keys]
            return torch.stack([torch.randn((C, L, L, L), generator=g) for g in gens]).to(device)

        def integrate(net, x, extra):
            extra2 = None if extra is None else torch.cat([extra, extra])
            for i in range(steps):
                t = torch.full((2 * n,), i / steps, device=device)
                v = net(torch.cat([x, x]), t, volume2, code2, extra2).float()
                v_cond, v_uncond = v[:n], v[n:]
                x = x + (v_uncond + guidance * (v_cond - v_uncond)) / steps
            return x

        xs = integrate(self.shape, noise(0), None)
        xm = integrate(self.material, noise(1), xs)
        return xs * self.shape_scale, xm * self.material_scale
