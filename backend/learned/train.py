"""``python -m backend train perception|vae|flow --out DIR``: train one network of a checkpoint.

Data comes from the scene generator's dev split (:mod:`backend.learned.data`), generated into
``DIR/data/`` once. Losses go to ``DIR/<network>.log.jsonl`` (one JSON line per logged step) and
the terminal. Every ``checkpoint_every`` steps and at the end the network is saved into ``DIR``
(``<network>.json`` + ``.safetensors``) with the optimiser state (``<network>.train.pt``), and a
later run with the same sizes resumes from there. Train ``vae`` before ``flow`` (the flow learns
in the VAE's latents, read from ``DIR``).

Under ``torchrun --nproc-per-node N -m backend train ...`` each process trains on its own share
of the rooms and DistributedDataParallel averages the gradients (gloo on the CPU, NCCL on GPUs);
process 0 writes the checkpoint.
"""

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

NETWORKS = ("perception", "vae", "flow")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config
    from backend.eval.synth import TIER_NAMES
    from backend.learned.config import PRESETS

    p.add_argument("network", choices=NETWORKS, help="which network to train")
    p.add_argument("--out", required=True, help="checkpoint folder (created; resumed when it holds this network)")
    p.add_argument("--preset", choices=list(PRESETS), default="small",
                   help="network sizes and training settings to start from (--config and flags override them)")
    p.add_argument("--tiers", default="sparse,cluttered",
                   help=f"comma-separated generator tiers the dev rooms cycle through ({', '.join(TIER_NAMES)})")
    config.add_arguments(p, sections=("learned",), top_level=False)


def _distributed():
    """(rank, world size, device) — initialising the process group under torchrun."""
    import torch
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def _rotation(theta: float) -> np.ndarray:
    from backend.geometry import yaw_rotation

    return yaw_rotation(theta).astype(np.float32)


class _Perception:
    """Batches of rooms for the instance network."""

    def __init__(self, examples, config, device):
        from backend.learned.perception_net import BoxBins, PerceptionNet

        self.examples, self.config, self.device = examples, config, device
        self.model = PerceptionNet(config.perception)
        self.bins = BoxBins(config.perception)

    def spec(self, model):
        from backend.learned.checkpoint import describe

        return describe(model)

    def loss(self, model, rng):
        import torch

        from backend.learned.data import point_features
        from backend.learned.perception_net import hungarian_loss

        feats, targets = [], []
        n = self.config.perception.points
        for _ in range(self.config.batch_size):
            e = self.examples[rng.integers(len(self.examples))]
            sub = np.sort(rng.choice(len(e.points), n, replace=len(e.points) < n))
            points, normals, centers, yaws = e.points[sub], e.normals[sub], e.centers, e.yaws
            if self.config.augment:
                theta = rng.uniform(0, 2 * np.pi)
                R = _rotation(theta)
                points, normals, centers, yaws = points @ R.T, normals @ R.T, centers @ R.T, yaws + theta
            feats.append(point_features(points, e.colors[sub], normals))
            labels = e.labels[sub]
            G = len(e.centers)
            enc = self.bins.encode(centers, yaws, e.extents)
            t = {k: torch.from_numpy(v).to(self.device) for k, v in enc.items()}
            t["masks"] = torch.from_numpy((labels[None] == np.arange(G)[:, None]).astype(np.float32)).to(self.device)
            t["center"] = torch.from_numpy(centers.astype(np.float32)).to(self.device)
            targets.append(t)
        out = model(torch.from_numpy(np.stack(feats)).to(self.device))
        return hungarian_loss(out, targets, self.bins)


class _VAE:
    """Batches of object fields for the VAE."""

    def __init__(self, examples, config, device):
        import torch

        from backend.learned.latent import FieldVAE

        self.fields = torch.from_numpy(np.concatenate([e.fields for e in examples]).astype(np.float32))
        self.config, self.device = config, device
        self.model = FieldVAE(config.vae)

    def spec(self, model):
        from backend.learned.checkpoint import describe

        return describe(model)

    def loss(self, model, rng):
        import torch

        pick = torch.from_numpy(rng.integers(len(self.fields), size=self.config.batch_size))
        field = self.fields[pick].to(self.device)
        generator = torch.Generator(device=self.device).manual_seed(int(rng.integers(2**31)))
        return model(field, generator)


class _Flow:
    """Batches of (VAE latents, packed observed points) for the cascaded flow."""

    def __init__(self, examples, config, device, folder: Path):
        import torch

        from backend.learned.checkpoint import load_network
        from backend.learned.flow import CascadedFlow
        from backend.learned.latent import object_grid

        vae, _ = load_network(folder, "vae", device)
        if vae.config.resolution != config.vae.resolution:
            from backend.errors import Fire3DError

            raise Fire3DError(f"{folder}/vae.json was trained at resolution {vae.config.resolution}, not "
                              f"{config.vae.resolution}: train the flow with the VAE's sizes.", code="bad_option")
        self.config, self.device = config, device
        fields = torch.from_numpy(np.concatenate([e.fields for e in examples]).astype(np.float32))
        with torch.no_grad():  # the flow learns the latents' means
            encoded = [vae.encode(fields[i:i + 16].to(device)) for i in range(0, len(fields), 16)]
        self.shape = torch.cat([shape[0] for shape, _ in encoded]).cpu()
        self.material = torch.cat([material[0] for _, material in encoded]).cpu()
        self.objects = []  # (points, colors, normals, pose, grid) of each object
        for e in examples:
            for g in range(len(e.centers)):
                m = e.labels == g
                box = e.box(g)
                self.objects.append((e.points[m], e.colors[m], e.normals[m], box.pose,
                                     object_grid(box.extents, config.vae.resolution)))
        self.model = CascadedFlow(config.flow, config.vae.latent_channels, config.vae.resolution // 4)
        self.model.shape_scale.fill_(float(self.shape.std()))
        self.model.material_scale.fill_(float(self.material.std()))

    def spec(self, model):
        from backend.learned.checkpoint import describe

        return describe(model, latent_channels=model.latent_channels, latent_cells=model.latent_cells)

    def loss(self, model, rng):
        import torch

        from backend.learned.data import condition_points

        pick = rng.integers(len(self.objects), size=self.config.batch_size)
        conds = [condition_points(*self.objects[i], self.config.flow.condition_points, rng) for i in pick]
        points = torch.from_numpy(np.concatenate(conds)).to(self.device)
        batch = torch.from_numpy(np.repeat(np.arange(len(conds)), [len(c) for c in conds])).to(self.device)
        generator = torch.Generator(device=self.device).manual_seed(int(rng.integers(2**31)))
        return model(self.shape[pick].to(self.device), self.material[pick].to(self.device), points, batch, generator)


def _objective(net, method: str):
    """The network's training call (``method``) as a module's ``forward``, which is what
    DistributedDataParallel hooks."""
    from torch import nn

    class Objective(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, *args):
            return getattr(self.net, method)(*args)

    return Objective()


def train(network: str, config, out: str | Path, tiers: list[str], log=print,
          seeds: list[int] | None = None) -> dict[str, float]:
    """Train ``network`` into checkpoint folder ``out``; return the last logged losses.

    ``seeds``: the dev-split rooms to train on (default: the first ``train_scenes`` of the split).
    """
    import torch

    from backend.errors import Fire3DError
    from backend.learned import checkpoint
    from backend.learned.data import DEV_SEEDS, dev_seeds, generate_room, load_example
    from backend.settings import to_dict

    checkpoint.set_threads(config.cpu_threads)
    rank, world, device = _distributed()
    out = Path(out)
    seeds = dev_seeds(config.train_scenes) if seeds is None else seeds
    if any(s not in DEV_SEEDS for s in seeds):
        raise Fire3DError(f"training uses dev-split seeds only ({DEV_SEEDS.start}-{DEV_SEEDS.stop - 1}); the others "
                          "are the test split's and are never trained on.",
                          code="bad_option")
    mine = [(tiers[i % len(tiers)], s) for i, s in enumerate(seeds)][rank::world]
    if not mine:
        raise Fire3DError(f"{world} processes but only {len(seeds)} training rooms: give each process at least one "
                          "(--learned.train-scenes).", code="bad_option")
    examples = []
    for n, (tier, seed) in enumerate(mine):
        examples.append(load_example(generate_room(out / "data", tier, seed, config), config))
        if rank == 0 and (n + 1) % 8 == 0:
            log(f"rooms ready: {n + 1}/{len(mine)}")
    examples = [e for e in examples if len(e.centers)]
    torch.manual_seed(config.seed)  # the initial weights: a run is repeatable (and every rank starts alike)
    task = {"perception": lambda: _Perception(examples, config, device), "vae": lambda: _VAE(examples, config, device),
            "flow": lambda: _Flow(examples, config, device, out)}[network]()
    model = task.model.to(device)

    opt = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=1e-4)
    step = 0
    state_path = out / f"{network}.train.pt"
    if checkpoint.has_network(out, network):
        spec = checkpoint.read_spec(out, network)
        wanted = task.spec(model)
        if spec.get("config") != wanted.get("config"):
            raise Fire3DError(f"{out}/{network}.json holds a {network} network of other sizes than this run asks "
                              "for; train into a new --out folder or use the sizes it was trained with.",
                              code="bad_option")
        loaded, _ = checkpoint.load_network(out, network, device)
        model.load_state_dict(loaded.state_dict())
        if state_path.is_file():
            state = torch.load(state_path, map_location=device, weights_only=True)
            opt.load_state_dict(state["optimizer"])
            step = int(state["step"])
        if rank == 0:
            log(f"resuming {network} from step {step}")
    trained = _objective(model, "forward" if network == "perception" else "loss")
    if world > 1:
        trained = torch.nn.parallel.DistributedDataParallel(trained)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.1 + 0.45 * (1 + math.cos(math.pi * min(s / config.train_steps, 1.0))), last_epoch=step - 1)

    def save():
        if rank == 0:
            checkpoint.save_network(out, network, model, task.spec(model))
            torch.save({"optimizer": opt.state_dict(), "step": step, "learned": to_dict(config)}, state_path)

    last: dict[str, float] = {}
    start = time.perf_counter()
    log_file = out / f"{network}.log.jsonl"
    model.train()
    while step < config.train_steps:
        rng = np.random.default_rng([config.seed, rank, step])
        losses = task.loss(trained, rng)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        schedule.step()
        step += 1
        if step % 20 == 0 or step == config.train_steps:
            last = {k: float(v.detach()) for k, v in losses.items()}
            if rank == 0:
                with open(log_file, "a") as f:
                    f.write(json.dumps({"step": step, "time_s": round(time.perf_counter() - start, 2), **last}) + "\n")
                if step % 100 == 0 or step == config.train_steps:
                    log(f"{network} step {step}/{config.train_steps}: " +
                        ", ".join(f"{k} {v:.4f}" for k, v in last.items()))
        if step % config.checkpoint_every == 0:
            save()
    save()
    model.eval()
    return last


def run(args: argparse.Namespace) -> int:
    from backend import config as job_config
    from backend.errors import Fire3DError
    from backend.eval.synth import TIER_NAMES
    from backend.learned.config import preset
    from backend.settings import overrides_from_arguments

    given = overrides_from_arguments(args, job_config.ReconstructConfig, job_config.ALIASES)
    unknown = sorted(set(given) - {"learned"})
    if unknown:
        raise Fire3DError("train reads only the learned section of a --config file; it also holds "
                          f"{', '.join(unknown)}. Put the learned settings in a file of their own, nested "
                          "under \"learned\".",
                          code="bad_option")
    config = preset(args.preset, given.get("learned"))
    tiers = [t.strip() for t in args.tiers.split(",") if t.strip()]
    bad = [t for t in tiers if t not in TIER_NAMES]
    if bad or not tiers:
        raise Fire3DError(f"unknown tier(s) {', '.join(bad) or '(none given)'}: choose from {', '.join(TIER_NAMES)}.",
                          code="bad_option")
    train(args.network, config, args.out, tiers)
    return 0
