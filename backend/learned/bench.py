"""Measurements of the learned engine: ``python -m backend.learned.bench ...``.

- ``compare --checkpoint DIR --tier T --seeds 1000-1011``: perception AP25 / AP50 and, with ground-truth
  perception, Chamfer / F1 of the learned engine next to the geometric engine's on the same
  generated test-split rooms; ``--record`` writes them to ``DIR/benchmark.json`` (what ``auto``
  reads).
- ``batching [--checkpoint DIR | --preset small] --objects 16``: the same objects sampled one at a
  time and in one packed batch: the largest difference of their fields and the speed-up.
- ``paper``: builds the ``paper`` preset, prints its parameter counts and times one forward pass
  of every network for 16 objects (CPU or the GPU).

Meshes for Chamfer come from the native marching cubes the meshing stage uses (no decimation,
no texturing), compared with the ground-truth meshes in world space.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np


def object_meshes(fields):
    """World-space trimesh per object of ``fields`` (None where nothing is solid)."""
    import fire3d_native
    import trimesh

    meshes = fire3d_native.mesh_sdf([fields.grid(b)[0] for b in range(len(fields))], fields.origin,
                                    fields.voxel_size, device="cpu") if len(fields) else []
    out = []
    for b, (v, f) in enumerate(meshes):
        if len(f) == 0:
            out.append(None)
            continue
        mesh = trimesh.Trimesh(v, f, process=False)
        mesh.apply_transform(fields.poses[b])
        out.append(mesh)
    return out


def scene_figures(capture_dir: Path, perception, reconstruction) -> dict:
    """Perception scene result and per-object surface metrics (GT perception) of one room."""
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.config import load_config
    from backend.eval import perception as perception_eval
    from backend.eval.mesh_metrics import split_chamfer, surface_metrics
    from backend.job import Job
    from backend.meshing.observed import observed_vertices
    from backend.perception.ground_truth import GroundTruthPerception

    capture = read_capture(capture_dir)
    gt = load_ground_truth(capture_dir)
    job = Job()
    t = time.perf_counter()
    instances = perception.perceive(capture, job)
    seconds_perception = time.perf_counter() - t
    result = perception_eval.evaluate_scene(capture, gt, perception_eval.prediction_from_instances(instances),
                                            capture_dir.name)
    gt_instances = GroundTruthPerception(load_config()).perceive(capture, job)
    t = time.perf_counter()
    fields = reconstruction.reconstruct(capture, gt_instances, job)
    seconds_reconstruction = time.perf_counter() - t
    by_id = {f"obj_{k:03d}": o for k, o in enumerate(gt.objects)}
    pairs = [(mesh, by_id[object_id].load_mesh()) for object_id, mesh in zip(fields.ids, object_meshes(fields))
             if mesh is not None]
    surfaces = [surface_metrics(mesh, gt_mesh) for mesh, gt_mesh in pairs]
    # Seen vs guessed as the exported GLB's _OBSERVED marks them (the meshes are already in world space).
    seen = observed_vertices(capture, [np.asarray(m.vertices) for m, _ in pairs],
                             [np.asarray(m.vertex_normals) for m, _ in pairs], [np.eye(4)] * len(pairs))
    split = [split_chamfer(mesh, flags, gt_mesh) for (mesh, gt_mesh), flags in zip(pairs, seen)]
    return {"perception": result, "surfaces": surfaces, "split": split, "missing": len(fields) - len(pairs),
            "s_perception": seconds_perception, "s_reconstruction": seconds_reconstruction}


def _mean(values: np.ndarray) -> float:
    """Mean over the objects that have the part (NaN: an object with no seen or no guessed surface)."""
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else float("nan")


def engine_figures(capture_dirs: list[Path], engine: str, checkpoint: str | None = None,
                   device: str = "cpu") -> dict[str, float]:
    """AP25 / AP50 of ``engine``'s perception and its Chamfer / F1 with GT perception, over rooms."""
    from backend.config import load_config
    from backend.eval import perception as perception_eval
    from backend.perception.engines import ENGINES as PERCEPTION
    from backend.reconstruction.engines import ENGINES as RECONSTRUCTION

    config = load_config({"engine": engine, "checkpoint": checkpoint, "device": device})
    perception, reconstruction = PERCEPTION.create(engine, config), RECONSTRUCTION.create(engine, config)
    rows = [scene_figures(Path(p), perception, reconstruction) for p in capture_dirs]
    summary = perception_eval.summarise([r["perception"] for r in rows])
    surfaces = [s for r in rows for s in r["surfaces"]]
    observed, guessed = (np.array([pair[i] for r in rows for pair in r["split"]]).reshape(-1) for i in (0, 1))
    return {"AP25": summary["AP25"], "AP50": summary["AP50"], "mIoU": summary["mIoU"],
            "chamfer_cm": float(np.mean([s.chamfer_cm for s in surfaces])) if surfaces else float("nan"),
            "f1_2cm": float(np.mean([s.f1_2cm for s in surfaces])) if surfaces else float("nan"),
            "f1_5cm": float(np.mean([s.f1_5cm for s in surfaces])) if surfaces else float("nan"),
            "chamfer_observed_cm": _mean(observed), "chamfer_guessed_cm": _mean(guessed),
            "objects_meshed": len(surfaces), "objects_empty": int(sum(r["missing"] for r in rows)),
            "s_perception": float(np.mean([r["s_perception"] for r in rows])),
            "s_reconstruction": float(np.mean([r["s_reconstruction"] for r in rows]))}


def beats(learned: dict, geometric: dict) -> dict[str, bool]:
    """Per stage, whether the learned figures beat the geometric ones (AP25 higher; Chamfer lower)."""
    return {"perception": learned["AP25"] > geometric["AP25"],
            "reconstruction": learned["chamfer_cm"] < geometric["chamfer_cm"]}


def compare(args) -> int:
    from backend.eval.perception import parse_seeds
    from backend.eval.synth import GENERATOR_VERSION, generate_scene

    seeds = parse_seeds(args.seeds)
    cache = Path(args.cache)
    paths = []
    for seed in seeds:
        path = cache / f"{args.tier}_{seed}_{args.width}x{args.height}_{args.frames}_g{GENERATOR_VERSION}"
        if not (path / "capture.json").exists():
            generate_scene(args.tier, seed, path, width=args.width, height=args.height, n_frames=args.frames)
        paths.append(path)
    rows = {"geometric": engine_figures(paths, "geometric"),
            "learned": engine_figures(paths, "learned", args.checkpoint, args.device)}
    keys = ["AP25", "AP50", "mIoU", "chamfer_cm", "chamfer_observed_cm", "chamfer_guessed_cm", "f1_2cm", "f1_5cm",
            "objects_meshed", "objects_empty", "s_perception", "s_reconstruction"]
    print(f"tier {args.tier}, seeds {args.seeds} ({args.width}x{args.height}, {args.frames} frames; test split)")
    widths = [max(10, len(k) + 2) for k in keys]
    print(f"{'engine':<10}" + "".join(f"{k:>{w}}" for k, w in zip(keys, widths)))
    for name, row in rows.items():
        print(f"{name:<10}" + "".join(f"{row[k]:>{w}.3f}" for k, w in zip(keys, widths)))
    result = beats(rows["learned"], rows["geometric"])
    print("learned beats geometric:", ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in result.items()))
    if args.record:
        record = {"format": "fire3d-benchmark", "version": 1, "tier": args.tier, "seeds": args.seeds,
                  "size": [args.width, args.height], "frames": args.frames, **rows, "beats_geometric": result}
        from backend.learned.record import FILE

        Path(args.checkpoint, FILE).write_text(json.dumps(record, indent=1) + "\n")
        print(f"recorded in {Path(args.checkpoint, FILE)}")
    return 0


def synthetic_conditions(n: int, points: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` condition point sets: points on random boxes in grid coordinates (for timing)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        half = rng.uniform(0.3, 0.9, 3)
        p = rng.uniform(-1, 1, (points, 3)) * half
        axis = rng.integers(3, size=points)
        p[np.arange(points), axis] = np.sign(p[np.arange(points), axis]) * half[axis]
        normal = np.zeros((points, 3))
        normal[np.arange(points), axis] = np.sign(p[np.arange(points), axis])
        out.append(np.concatenate([p, np.tile(rng.uniform(0, 1, 3), (points, 1)), normal], 1).astype(np.float32))
    return out


def batching(vae, flow, config, n_objects: int, device, repeats: int = 2) -> dict[str, float]:
    """One packed batch of ``n_objects`` against one object at a time: max field difference, seconds, speed-up."""
    from dataclasses import replace

    from backend.learned.engines import sample_fields

    conditions = synthetic_conditions(n_objects, flow.config.condition_points)
    keys = list(range(n_objects))
    timings = {}
    fields = {}
    for name, chunk in (("one_at_a_time", 1), ("batched", n_objects)):
        cfg = replace(config, batch_objects=chunk)
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            fields[name] = sample_fields(vae, flow, conditions, keys, cfg, device)
            best = min(best, time.perf_counter() - t)
        timings[name] = best
    difference = float(np.abs(fields["batched"] - fields["one_at_a_time"]).max())
    return {"objects": n_objects, "max_abs_difference": difference,
            "s_one_at_a_time": timings["one_at_a_time"], "s_batched": timings["batched"],
            "speedup": timings["one_at_a_time"] / timings["batched"]}


def run_batching(args) -> int:
    from backend.config import load_config
    from backend.learned.checkpoint import load_network, resolve_device

    device = resolve_device(args.device)
    if args.checkpoint:
        vae, _ = load_network(args.checkpoint, "vae", device)
        flow, _ = load_network(args.checkpoint, "flow", device)
        what = f"checkpoint {args.checkpoint}"
    else:  # timing does not depend on the weights: untrained networks of the preset's sizes
        import torch

        from backend.learned.config import preset
        from backend.learned.flow import CascadedFlow
        from backend.learned.latent import FieldVAE

        cfg = preset(args.preset)
        torch.manual_seed(0)
        vae = FieldVAE(cfg.vae).to(device).eval()
        flow = CascadedFlow(cfg.flow, cfg.vae.latent_channels, cfg.vae.resolution // 4).to(device).eval()
        what = f"untrained {args.preset} preset"
    r = batching(vae, flow, load_config().learned, args.objects, device)
    print(f"{what}, {r['objects']} objects on {device}: one at a time {r['s_one_at_a_time']:.3f} s, one packed batch "
          f"{r['s_batched']:.3f} s, speed-up {r['speedup']:.2f}x; "
          f"largest field difference {r['max_abs_difference']:.2e}")
    return 0


def run_paper(args) -> int:
    import torch

    from backend.learned.checkpoint import resolve_device
    from backend.learned.config import preset
    from backend.learned.engines import autocast, sample_fields
    from backend.learned.flow import CascadedFlow
    from backend.learned.latent import FieldVAE
    from backend.learned.perception_net import PerceptionNet

    device = resolve_device(args.device)
    cfg = preset("paper")
    torch.manual_seed(0)
    nets = {"perception": PerceptionNet(cfg.perception), "vae": FieldVAE(cfg.vae),
            "flow": CascadedFlow(cfg.flow, cfg.vae.latent_channels, cfg.vae.resolution // 4)}
    total = 0
    for name, net in nets.items():
        count = sum(p.numel() for p in net.parameters())
        total += count
        print(f"paper {name}: {count / 1e6:.2f} M parameters")
        net.to(device).eval()
    print(f"paper total: {total / 1e6:.2f} M parameters ({total * 4 / 2**20:.0f} MiB as float32)")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    with torch.no_grad(), autocast(device):
        features = torch.randn(1, cfg.perception.points, 9, device=device)
        t = time.perf_counter()
        out = nets["perception"](features)
        if device.type == "cuda":
            torch.cuda.synchronize()
        print(f"perception forward, 1 room of {cfg.perception.points} points: {time.perf_counter() - t:.2f} s; "
              f"masks {tuple(out['masks'].shape)}")
    conditions = synthetic_conditions(args.objects, cfg.flow.condition_points)
    t = time.perf_counter()
    fields = sample_fields(nets["vae"], nets["flow"], conditions, list(range(args.objects)), cfg, device)
    if device.type == "cuda":
        torch.cuda.synchronize()
    print(f"generation, {args.objects} objects in one packed batch ({cfg.steps} Euler steps per stage, CFG): "
          f"{time.perf_counter() - t:.2f} s; fields {fields.shape}")
    if device.type == "cuda":
        print(f"peak GPU memory {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB")
    return 0


def main(argv=None) -> int:
    from backend.errors import Fire3DError

    p = argparse.ArgumentParser(prog="python -m backend.learned.bench", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("compare", help="learned vs geometric on generated test-split rooms")
    c.add_argument("--checkpoint", required=True)
    c.add_argument("--tier", default="sparse")
    c.add_argument("--seeds", default="1000-1003", help="test-split seeds (1000-1999), e.g. 1000-1011")
    c.add_argument("--width", type=int, default=160)
    c.add_argument("--height", type=int, default=120)
    c.add_argument("--frames", type=int, default=30)
    c.add_argument("--cache", default="out/bench-rooms", help="where generated rooms are kept")
    c.add_argument("--record", action="store_true", help="write the figures to CHECKPOINT/benchmark.json")
    c.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"])
    b = sub.add_parser("batching", help="packed batch vs one object at a time")
    b.add_argument("--checkpoint", help="its VAE and flow (default: untrained networks of --preset)")
    b.add_argument("--preset", default="small", help="sizes of the untrained networks without --checkpoint")
    b.add_argument("--objects", type=int, default=16)
    b.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"])
    q = sub.add_parser("paper", help="instantiate the paper preset, count parameters, one forward pass")
    q.add_argument("--objects", type=int, default=16)
    q.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    args = p.parse_args(argv)
    try:
        return {"compare": compare, "batching": run_batching, "paper": run_paper}[args.what](args)
    except Fire3DError as exc:
        print(f"error: {exc}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
