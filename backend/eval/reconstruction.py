"""``python -m backend eval reconstruction``: complete textured objects against ground truth.

Per matched object: Chamfer distance (cm, mean of both directions) over the whole surface and
separately over its observed and its completed (guessed) parts (the GLB's ``_OBSERVED``), F1 at 2 and
5 cm, normal consistency against the GT mesh, and colour PSNR of the re-rendered textured objects against
the capture on that object's pixels. Per scene: seconds per stage (perception, shape, meshing,
UV, baking; total and per object). ``--scaling`` reconstructs scenes of 2, 4, 8 and 16 objects
to show how the cost grows with the object count.

    python -m backend eval reconstruction --capture DIR --scene OUT
    python -m backend eval reconstruction --suite --tier sparse --seeds 0-11 --gt-perception
    python -m backend eval reconstruction --scaling 2,4,8,16
"""

import argparse
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from backend.eval.mesh_metrics import SurfaceMetrics, psnr, split_chamfer, surface_metrics
from backend.eval.perception import benchmark_captures, parse_seeds
from backend.geometry import transform_points

STAGES = ("perception", "reconstruction", "meshing", "uv", "baking", "export", "total")


@dataclass
class ObjectResult:
    gt_id: str
    pred_id: str
    metrics: SurfaceMetrics
    watertight: bool
    chamfer_observed_cm: float = float("nan")
    """Chamfer of the part a camera saw."""
    chamfer_guessed_cm: float = float("nan")
    """Chamfer of the completed part."""
    observed_share: float = float("nan")
    """scene.json's ``observed_share`` of the object."""


@dataclass
class SceneResult:
    name: str
    objects: list[ObjectResult]
    n_gt: int
    psnr_db: float
    timings_s: dict[str, float]
    n_pred: int
    extra: dict = field(default_factory=dict)


def _world_mesh(scene_dir: Path, entry):
    from backend.export.scene_writer import load_object_glb

    tm = load_object_glb(scene_dir / entry.mesh)
    # process=True welds the copies of vertices that UV seams split, so closedness is checkable.
    mesh = trimesh.Trimesh(tm.vertices, tm.faces, process=True)
    world = mesh.copy()
    world.apply_transform(entry.pose)
    return mesh, world, tm


def match_objects(pred_boxes, gt_boxes, threshold: float = 0.1) -> list[tuple[int, int]]:
    """One-to-one matches (pred, gt) maximising total 3D box IoU, each above ``threshold``."""
    from scipy.optimize import linear_sum_assignment

    from backend.box_iou import iou_matrix

    if not pred_boxes or not gt_boxes:
        return []
    iou = iou_matrix(pred_boxes, gt_boxes)
    rows, cols = linear_sum_assignment(-iou)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if iou[r, c] >= threshold]


def render_psnr(capture, gt, scene_dir: Path, pairs: list[tuple[object, object, int]], frame_step: int = 5) -> float:
    """PSNR of the textured objects ray-cast into the capture's frames, on matched objects' pixels.

    ``pairs``: (TexturedMesh in object frame, pose, GT instance value) per matched object.
    """
    import open3d as o3d

    if not pairs:
        return float("nan")
    scene = o3d.t.geometry.RaycastingScene()
    meshes = []
    for tm, pose, value in pairs:
        v = transform_points(pose, np.asarray(tm.vertices, np.float64)).astype(np.float32)
        geom_id = scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(np.asarray(tm.faces, np.uint32)))
        meshes.append((geom_id, tm, value))
    by_geom = {g: (tm, value) for g, tm, value in meshes}
    errors = []
    for i in range(0, len(capture.frames), frame_step):
        frame = capture.frames[i]
        inst = gt.instances_of_frame(frame)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(frame.K), o3d.core.Tensor(np.linalg.inv(frame.T_world_cam)), frame.width, frame.height)
        hit = scene.cast_rays(rays)
        geom = hit["geometry_ids"].numpy()
        prim = hit["primitive_ids"].numpy()
        bary = hit["primitive_uvs"].numpy()
        for g, (tm, value) in by_geom.items():
            mask = (geom == g) & (inst == value)
            if not mask.any():
                continue
            errors.append((tm.base_color_at(prim[mask], bary[mask]), frame.rgb[mask]))
    if not errors:
        return float("nan")
    return psnr(np.concatenate([e[0] for e in errors]), np.concatenate([e[1] for e in errors]))


def evaluate_scene(capture_dir: Path, scene_dir: Path) -> SceneResult:
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.capture.types import CaptureConfig
    from backend.export.scene_writer import read_scene

    gt = load_ground_truth(capture_dir)
    manifest = read_scene(scene_dir)
    preds = [e for e in manifest.objects if e.kind == "object"]
    loaded = [_world_mesh(scene_dir, e) for e in preds]
    matches = match_objects([e.obb for e in preds], [o.obb for o in gt.objects])
    results, pairs = [], []
    for p, g in matches:
        local, world, tm = loaded[p]
        gt_obj = gt.objects[g]
        gt_mesh = gt_obj.load_mesh()
        result = ObjectResult(gt_obj.id, preds[p].id, surface_metrics(world, gt_mesh), bool(local.is_watertight))
        if tm.observed is not None:
            as_written = trimesh.Trimesh(transform_points(preds[p].pose, tm.vertices), tm.faces, process=False)
            result.chamfer_observed_cm, result.chamfer_guessed_cm = split_chamfer(as_written, tm.observed, gt_mesh)
            result.observed_share = preds[p].observed_share if preds[p].observed_share is not None else float("nan")
        results.append(result)
        pairs.append((tm, preds[p].pose, gt_obj.instance_value))
    capture = read_capture(capture_dir, CaptureConfig(max_frames=manifest.capture.get("frames")))
    return SceneResult(name=capture_dir.name, objects=results, n_gt=len(gt.objects),
                       psnr_db=render_psnr(capture, gt, scene_dir, pairs), timings_s=dict(manifest.timings_s),
                       n_pred=len(preds))


def summarise(results: list[SceneResult]) -> dict[str, float]:
    objs = [o for r in results for o in r.objects]

    def mean(values):
        values = [v for v in values if np.isfinite(v)]
        return float(np.mean(values)) if values else float("nan")

    out = {
        "objects matched": float(len(objs)),
        "objects in GT": float(sum(r.n_gt for r in results)),
        "chamfer_cm": mean([o.metrics.chamfer_cm for o in objs]),
        "chamfer_observed_cm": mean([o.chamfer_observed_cm for o in objs]),
        "chamfer_guessed_cm": mean([o.chamfer_guessed_cm for o in objs]),
        "observed_share": mean([o.observed_share for o in objs]),
        "F1@2cm": mean([o.metrics.f1_2cm for o in objs]),
        "F1@5cm": mean([o.metrics.f1_5cm for o in objs]),
        "normal_consistency": mean([o.metrics.normal_consistency for o in objs]),
        "psnr_db": mean([r.psnr_db for r in results]),
        "watertight share": mean([float(o.watertight) for o in objs]),
    }
    for stage in STAGES:
        out[f"{stage}_s"] = mean([r.timings_s.get(stage, np.nan) for r in results])
    return out


def format_summary(title: str, summary: dict[str, float]) -> str:
    lines = [title]
    for k, v in summary.items():
        lines.append(f"  {k:<22} {v:10.3f}")
    return "\n".join(lines)


def format_timings(rows: list[tuple[str, int, dict[str, float]]]) -> str:
    """Per-stage seconds, total and per object, one row per scene (the paper's table layout)."""
    head = f"{'scene':<28}{'objects':>8}" + "".join(f"{s:>15}" for s in STAGES)
    lines = [head, f"{'':<36}" + "".join(f"{'total/per obj':>15}" for _ in STAGES)]
    for name, n, t in rows:
        cells = "".join(f"{t.get(s, float('nan')):7.2f}/{t.get(s, float('nan')) / max(n, 1):<7.2f}" for s in STAGES)
        lines.append(f"{name:<28}{n:>8}{cells}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--capture", help="benchmark capture folder (with gt/)")
    p.add_argument("--scene", help="scene folder reconstructed from --capture")
    p.add_argument("--suite", action="store_true", help="generate benchmark captures, reconstruct and evaluate")
    p.add_argument("--tier", default="sparse", choices=("sparse", "cluttered", "noisy"))
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-11"), help="e.g. 0-11 or 0,3,5")
    p.add_argument("--gt-perception", action="store_true", help="use ground-truth instances (isolates reconstruction)")
    p.add_argument("--scaling", help="comma-separated object counts, e.g. 2,4,8,16: timing vs object count")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--texture-size", type=int, choices=(512, 1024, 2048), default=1024)
    p.add_argument("--texture-fit", choices=("capture", "fixed"), default="capture",
                   help="atlas sizes fitted to the capture's pixel footprint (the default) or all at --texture-size")
    p.add_argument("--work-dir", help="where generated captures and scenes go (default: a temporary folder)")


def reconstruct_benchmark(capture: Path, out: Path, gt_perception: bool, texture_size: int,
                          texture_fit: str = "capture", physics: dict | None = None) -> float:
    """Reconstruct a benchmark capture (every frame) into ``out``, replacing an earlier run's scene there;
    ``physics``: settings of the physics section to change."""
    from backend.config import load_config
    from backend.pipeline import run_reconstruction

    config = load_config({"capture": {"max_frames": 0},
                          "meshing": {"texture_size": texture_size, "texture_fit": texture_fit},
                          "perception": {"engine": "ground_truth" if gt_perception else "auto"},
                          "physics": physics or {}})
    t = time.perf_counter()
    run_reconstruction(capture, out, config, overwrite=True)
    return time.perf_counter() - t


def run(args: argparse.Namespace) -> int:
    from backend.errors import Fire3DError

    if args.capture and args.scene:
        result = evaluate_scene(Path(args.capture), Path(args.scene))
        print(format_summary(f"{result.name}: {len(result.objects)}/{result.n_gt} objects matched",
                             summarise([result])))
        return 0
    if not (args.suite or args.scaling):
        raise Fire3DError("give --capture and --scene, or --suite, or --scaling (see --help).")

    from backend.eval.synth import GENERATOR_VERSION, generate_scene

    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="fire3d-eval-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.scaling:
        rows = []
        for n in [int(x) for x in args.scaling.split(",")]:
            cap = work / f"scaling_{args.tier}_n{n}_g{GENERATOR_VERSION}"
            if not (cap / "capture.json").is_file():
                generate_scene(args.tier, 0, cap, args.width, args.height, args.frames, n_objects=n)
            out = work / f"scaling_{args.tier}_n{n}_scene"
            wall = reconstruct_benchmark(cap, out, args.gt_perception, args.texture_size, args.texture_fit)
            from backend.export.scene_writer import read_scene

            manifest = read_scene(out)
            n_obj = sum(1 for e in manifest.objects if e.kind == "object")
            rows.append((f"{n} objects", n_obj, dict(manifest.timings_s)))
            print(f"{n} objects: {wall:.1f} s wall", flush=True)
        print(format_timings(rows))
        base = rows[0][2]["total"]
        for name, n_obj, t in rows:
            print(f"  {name:<12} total {t['total']:6.2f} s  ×{t['total'] / base:5.2f} vs {rows[0][0]} "
                  f"(objects ×{n_obj / max(rows[0][1], 1):.1f})")
        return 0

    results, rows = [], []
    captures = benchmark_captures([args.tier], args.seeds, args.width, args.height, args.frames, work)[args.tier]
    for cap in captures:
        out = work / f"{cap.name}_scene{'_gt' if args.gt_perception else ''}"
        reconstruct_benchmark(cap, out, args.gt_perception, args.texture_size, args.texture_fit)
        r = evaluate_scene(cap, out)
        results.append(r)
        rows.append((r.name, r.n_pred, r.timings_s))
        s = summarise([r])
        print(f"{r.name}: {len(r.objects)}/{r.n_gt} matched  chamfer {s['chamfer_cm']:.2f} cm  "
              f"F1@2 {s['F1@2cm']:.3f}  F1@5 {s['F1@5cm']:.3f}  NC {s['normal_consistency']:.3f}  "
              f"PSNR {r.psnr_db:.2f} dB  total {r.timings_s.get('total', float('nan')):.1f} s", flush=True)
    mode = "GT perception" if args.gt_perception else "inferred perception"
    print(format_summary(f"\n{args.tier} tier, {len(results)} scenes, {mode}:", summarise(results)))
    print(format_timings(rows))
    return 0
