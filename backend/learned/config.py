"""Settings of the learned FIRE3D engine: network sizes (per network), training and sampling.

Every size is a field here; the presets ``small`` (the default sizes) and ``paper`` (the
paper's scale) are sets of overrides of these fields (:data:`PRESETS`). A checkpoint records the
sizes it was trained with, so inference builds its networks from the checkpoint, not from here;
the job's ``learned`` section still sets how sampling runs (steps, guidance, thresholds).
"""

from dataclasses import dataclass, field

from backend.settings import bounded


@dataclass
class PerceptionNetConfig:
    """The instance network: point encoder and DETR-style decoder."""

    points: int = bounded(2048, 64)
    """Fused points fed to the network (a fixed random subsample; masks reach the rest by nearest point)."""
    width: int = bounded(64, 8)
    """Feature width of the point encoder and of the decoder."""
    encoder_layers: int = bounded(2, 1)
    """Neighbourhood (kNN max-pool) layers of the point encoder."""
    neighbours: int = bounded(16, 2)
    """Nearest neighbours each encoder layer pools over."""
    decoder_layers: int = bounded(2, 1)
    """Transformer decoder layers (self-attention between queries, cross-attention to points)."""
    heads: int = bounded(4, 1)
    """Attention heads."""
    queries: int = bounded(24, 1)
    """K: object queries, the most objects one scene can hold."""
    position_bins: int = bounded(32, 2)
    """Bins per axis for the box centre over :attr:`room_extent`."""
    yaw_bins: int = bounded(12, 2)
    """Bins for the box yaw over [0, π) (a box is symmetric under half turns)."""
    size_bins: int = bounded(16, 2)
    """Bins per axis for log box size between :attr:`min_size` and :attr:`max_size`."""
    room_extent: float = bounded(8.0, 0.5, 100.0)
    """Metres: box centres are binned over [−extent/2, extent/2] in x and y and [0, extent/2] in z."""
    min_size: float = bounded(0.03, 0.001, 10.0)
    """Metres: the smallest box side the size bins cover."""
    max_size: float = bounded(3.0, 0.01, 50.0)
    """Metres: the largest box side the size bins cover."""


@dataclass
class VAEConfig:
    """The per-object latent: a 3D convolutional VAE over the object's TSDF + PBR voxel field."""

    resolution: int = bounded(32, 8)
    """Samples per side of each object's cubic field (a multiple of 4: two stride-2 stages)."""
    latent_channels: int = bounded(8, 1)
    """C of the shape latent (resolution/4)³ × C; the material latent has as many."""
    width: int = bounded(32, 4)
    """Channels of the first convolution (doubled at each downsampling)."""
    kl_weight: float = bounded(1e-4, 0.0, 10.0)
    """Weight of the KL term in training."""
    truncation_voxels: float = bounded(3.0, 0.5, 64.0)
    """The TSDF is clipped to this many voxels and scaled to [−1, 1]."""


@dataclass
class FlowConfig:
    """Point-cloud-conditioned rectified flow over the latents: shape first, then material."""

    width: int = bounded(64, 8)
    """Channels of the latent-space network."""
    blocks: int = bounded(3, 1)
    """Residual 3D convolution blocks per stage network."""
    condition_points: int = bounded(512, 16)
    """Observed points of an object the condition encoder reads."""
    condition_width: int = bounded(64, 8)
    """Width of the point-cloud condition encoder."""
    condition_dropout: float = bounded(0.1, 0.0, 1.0)
    """Share of training examples with the condition dropped (for classifier-free guidance)."""


@dataclass
class LearnedConfig:
    """The learned engine: network sizes (trained with), training, and how inference samples."""

    perception: PerceptionNetConfig = field(default_factory=PerceptionNetConfig)
    """Instance network sizes."""
    vae: VAEConfig = field(default_factory=VAEConfig)
    """Latent autoencoder sizes."""
    flow: FlowConfig = field(default_factory=FlowConfig)
    """Flow-matching network sizes."""
    steps: int = bounded(8, 1, 256)
    """Euler steps of each flow stage at sampling time."""
    guidance: float = bounded(1.5, 0.0, 20.0)
    """Classifier-free guidance scale (1: none; 0: unconditional)."""
    seed: int = bounded(0, 0, 2**31 - 1)
    """Seed of the sampling noise (per object, so batched and one-at-a-time runs agree)."""
    validity_threshold: float = bounded(0.5, 0.0, 1.0)
    """Queries whose validity is below this are not objects."""
    nms_iou: float = bounded(0.3, 0.0, 1.0)
    """Of two predicted boxes overlapping by more than this 3D IoU, the lower-scored is dropped."""
    cpu_threads: int = bounded(0, 0)
    """Threads torch uses on the CPU; 0 keeps torch's default (one per core). On a busy shared
    machine 1 is several times faster than contending for every core."""
    batch_objects: int = bounded(64, 1)
    """Objects sampled together in one packed batch (more are split into several)."""
    train_steps: int = bounded(2000, 1)
    """Optimiser steps of a training run."""
    learning_rate: float = bounded(1e-3, 0.0)
    """AdamW learning rate (cosine-decayed to a tenth)."""
    batch_size: int = bounded(4, 1)
    """Scenes (perception) or objects (vae, flow) per optimiser step and process."""
    train_scenes: int = bounded(64, 1)
    """Dev-split rooms generated for training."""
    scene_objects: int | None = bounded(None, 1, 16)
    """Objects per generated training room; None draws 6–16 as the benchmark does."""
    image_size: tuple[int, int] = bounded((160, 120), 16, 4096)
    """Width and height of the generated training frames."""
    frames: int = bounded(30, 1)
    """Frames per generated training room."""
    augment: bool = True
    """Turn each room the instance network trains on by a random angle about +Z."""
    checkpoint_every: int = bounded(200, 1)
    """Steps between saved checkpoints (training resumes from the last one)."""


PRESETS: dict[str, dict] = {
    "small": {},
    "paper": {
        "perception": {"points": 16384, "width": 256, "encoder_layers": 4, "neighbours": 16,
                       "decoder_layers": 6, "heads": 8, "queries": 64, "position_bins": 64, "yaw_bins": 24,
                       "size_bins": 32},
        "vae": {"resolution": 64, "latent_channels": 16, "width": 64},
        "flow": {"width": 256, "blocks": 8, "condition_points": 2048, "condition_width": 256},
        "steps": 25, "guidance": 3.0, "train_steps": 200000, "batch_size": 16, "train_scenes": 5000,
        "image_size": [320, 240], "frames": 60,
    },
    "tiny": {
        "perception": {"points": 384, "width": 32, "encoder_layers": 2, "neighbours": 8, "decoder_layers": 2,
                       "queries": 8},
        "vae": {"resolution": 16, "latent_channels": 4, "width": 8},
        "flow": {"width": 32, "blocks": 2, "condition_points": 256, "condition_width": 32},
        "steps": 8, "learning_rate": 3e-3, "batch_size": 2, "train_scenes": 2, "scene_objects": 3,
        "image_size": [96, 72], "frames": 12, "augment": False,
        "cpu_threads": 1,
    },
    "small-cpu": {
        "perception": {"points": 1024},
        "vae": {"resolution": 24, "width": 16},
        "train_scenes": 48, "checkpoint_every": 100, "cpu_threads": 1,
    },
}
"""Named sets of overrides: ``small`` (the defaults), ``paper``, ``tiny`` (the overfitting test) and
``small-cpu``: ``small`` cut to what trains in about an hour on two shared CPU cores (half the points,
a 24³ field and a narrower VAE: the 32³ VAE costs about 9 CPU seconds a step), the shipped checkpoint's."""


def preset(name: str, overrides: dict | None = None) -> LearnedConfig:
    """The :class:`LearnedConfig` of preset ``name`` with ``overrides`` (nested dict) on top."""
    from backend.errors import Fire3DError
    from backend.settings import from_dict, merge

    if name not in PRESETS:
        raise Fire3DError(f"there is no learned preset {name!r}; the presets are {', '.join(PRESETS)}.",
                          code="bad_option")
    config = from_dict(LearnedConfig, merge(PRESETS[name], overrides or {}))
    if config.vae.resolution % 4:
        raise Fire3DError(f"option learned.vae.resolution must be a multiple of 4 (two stride-2 stages), not "
                          f"{config.vae.resolution}.", code="bad_option")
    return config
