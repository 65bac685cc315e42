"""``python -m backend eval rgb``: camera poses, metric depth and scale estimated from RGB only, against truth.

Each synthetic room (``backend.eval.synth``; ``--textured`` gives every surface fine texture, the
default leaves the tier's plain walls) is written as an RGB-only capture (depth, poses and
intrinsics withheld) and read back through the capture layer, which estimates them. Scores:

- registered share of keyframes;
- ATE: RMS camera-centre error in cm after a Sim(3) (Umeyama) alignment with the true path;
- scale error: how far the metric estimate's scale is from the truth, in %;
- depth AbsRel and δ<1.25 over pixels with both an estimate and truth (after the same alignment's
  scale, i.e. of the metric estimate as the user gets it, not rescaled per frame);
- completeness: share of the true-valid pixels that got an estimate, over all and over object pixels;
- seconds (wall and CPU) per estimation step;
- with ``--scene``: the estimate moved into the true world by the same Sim(3), then perception AP25
  (our perception against the true boxes) and reconstruction Chamfer with ground-truth perception
  (the room's own labels on the estimated depth), beside the same two scores from the true RGB-D of
  the same keyframes: what estimating poses and depth costs the later stages.

``--icl`` runs the same on the ICL-NUIM living room colour frames (development data), its depth and
trajectory withheld. ``--kitchen`` reports how many of the 25 kitchen photos register and runs
the whole job, saving a preview. Wall-clock figures on a shared machine are noisy: CPU seconds
are printed beside them.
"""

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tier", default="cluttered", choices=("sparse", "cluttered", "noisy"))
    p.add_argument("--seeds", default="0", help="synthetic room seeds, e.g. 0-3 or 0,5 (dev split 0-5, test 100+)")
    p.add_argument("--textured", choices=("yes", "no", "both"), default="both",
                   help="fine texture on every surface (yes), the tier's own plain walls (no), or both")
    p.add_argument("--frames", type=int, default=180,
                   help="frames rendered per room; keyframe selection keeps --max-frames of them (capture settings)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--icl", action="store_true", help="also the ICL-NUIM living room (development data)")
    p.add_argument("--icl-frames", type=int, default=60)
    p.add_argument("--kitchen", metavar="PREVIEW.png", default=None,
                   help="also the 25 kitchen photos: registration, then the whole job with a preview saved here")
    p.add_argument("--data", default=None, help="development data folder (default ../shared/data)")
    p.add_argument("--json", metavar="FILE", default=None, help="write the figures as JSON too")
    p.add_argument("--config", metavar="FILE.json", dest="config_file", default=None,
                   help="capture settings (nested as scene.json's \"config\") for the estimation")
    p.add_argument("--scene", action="store_true",
                   help="also perception AP25 and GT-perception Chamfer, estimated against true RGB-D (minutes)")
    p.add_argument("--poses", choices=("sfm", "track"), default="sfm",
                   help="sfm: estimate the cameras; track: give the true cameras as a camera track (as from a "
                        "Blender solve, in another world frame), so only depth is estimated")
    p.add_argument("--texture-size", type=int, choices=(512, 1024, 2048), default=512,
                   help="texture size of the --scene reconstructions")


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising ``|| s R source + t - target ||`` over (N, 3) point sets."""
    ms, mt = source.mean(0), target.mean(0)
    a, b = source - ms, target - mt
    U, S, Vt = np.linalg.svd(b.T @ a / len(a))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / (a ** 2).sum() * len(a))
    return s, R, mt - s * R @ ms


def pose_scores(estimated: list[np.ndarray], truth: list[np.ndarray]) -> dict:
    """ATE (cm, after Sim(3) alignment) and the scale error (%) of estimated camera-to-world poses, and the
    levelling: the tilt (degrees) of the estimate's +Z in the true world, and the true height (cm) of its floor
    (z = 0) under the cameras."""
    A = np.stack([T[:3, 3] for T in estimated])
    B = np.stack([T[:3, 3] for T in truth])
    s, R, t = umeyama(A, B)
    err = np.linalg.norm((s * (R @ A.T)).T + t - B, axis=1)
    under = np.c_[A[:, :2], np.zeros(len(A))]
    floor = (s * (R @ under.T)).T + t
    return {"ate_cm": float(np.sqrt((err ** 2).mean()) * 100), "scale_error_pct": float(abs(1.0 / s - 1.0) * 100),
            "alignment_scale": s, "tilt_deg": float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))),
            "floor_cm": float(np.mean(floor[:, 2]) * 100)}


def depth_scores(estimated: list[np.ndarray], truth: list[np.ndarray], objects: list[np.ndarray] | None = None,
                 scale: float = 1.0) -> dict:
    """AbsRel, δ<1.25 and completeness of estimated depth maps (multiplied by ``scale``) against truth."""
    ratios, rel = [], []
    covered = total = covered_obj = total_obj = 0
    for k, (d, g) in enumerate(zip(estimated, truth)):
        d = d * scale
        valid_g = g > 0
        both = valid_g & (d > 0)
        rel.append(np.abs(d[both] - g[both]) / g[both])
        ratios.append(np.maximum(d[both] / g[both], g[both] / d[both]))
        covered += both.sum()
        total += valid_g.sum()
        if objects is not None:
            obj = valid_g & (objects[k] >= 2)
            covered_obj += (obj & (d > 0)).sum()
            total_obj += obj.sum()
    rel_all, ratio_all = np.concatenate(rel), np.concatenate(ratios)
    out = {"abs_rel": float(rel_all.mean()) if len(rel_all) else float("nan"),
           "delta1": float((ratio_all < 1.25).mean()) if len(ratio_all) else 0.0,
           "completeness": float(covered / max(total, 1))}
    if objects is not None:
        out["completeness_objects"] = float(covered_obj / max(total_obj, 1))
    return out


def rgb_only_copy(capture, folder: Path) -> Path:
    """Write ``capture``'s colour frames alone (no depth, K, poses or gt) as a capture v1 folder."""
    from backend.capture.writer import write_capture

    frames = [replace(f, depth=None, K=None, T_world_cam=None, source=f"{i:06d}.png")
              for i, f in enumerate(capture.frames)]
    return write_capture(replace(capture, frames=frames, up=None, gt_dir=None, estimated=None), folder)


def _cpu() -> float:
    import os

    t = os.times()
    return t.user + t.system


TRACK_WORLD = np.array([[1.0, 0, 0, 0.3], [0, 0.45, -0.89, -1.0], [0, 0.89, 0.45, 2.0], [0, 0, 0, 1]])
"""A tilted world frame for ``--poses track`` (a Blender solve before Set Floor): levelling must undo it."""


def write_true_track(truth, path: Path) -> Path:
    """``truth``'s cameras as a camera_track.json (DESIGN.md), metric, in :data:`TRACK_WORLD`'s frame."""
    R, _ = np.linalg.qr(TRACK_WORLD[:3, :3])
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R * np.sign(np.diag(R)), TRACK_WORLD[:3, 3]  # an exact rotation
    f0 = truth.frames[0]
    track = {"width": f0.width, "height": f0.height, "K": np.asarray(f0.K).tolist(),
             "distortion": {"model": "polynomial", "k1": 0.0, "k2": 0.0, "k3": 0.0}, "scale_is_metric": True,
             "frames": [{"frame": i, "T_world_cam": (G @ f.T_world_cam).tolist()} for i, f in enumerate(truth.frames)]}
    path.write_text(json.dumps(track))
    return path


def evaluate_capture(truth, instances: list[np.ndarray] | None, options, workdir: Path, poses: str = "sfm",
                     gt=None, texture_size: int = 512) -> dict:
    """Estimate ``truth``'s poses and depth from its colour alone and score them (and, given ``gt``, the scene)."""
    from backend.capture import read_capture

    rgb_dir = rgb_only_copy(truth, workdir / "rgb_only")
    if poses == "track":
        track = write_true_track(truth, workdir / "camera_track.json")
        options = replace(options, estimate=replace(options.estimate, camera_track=str(track)))
    wall, cpu = time.perf_counter(), _cpu()
    est = read_capture(rgb_dir, options)
    wall, cpu = time.perf_counter() - wall, _cpu() - cpu
    index = [int(f.source.split(".")[0]) for f in est.frames]
    poses = pose_scores([f.T_world_cam for f in est.frames], [truth.frames[i].T_world_cam for i in index])
    # Depth is scored as delivered (metric), so a wrong scale shows in AbsRel too.
    depth = depth_scores([f.depth for f in est.frames], [truth.frames[i].depth for i in index],
                         None if instances is None else [instances[i] for i in index])
    depth_aligned = depth_scores([f.depth for f in est.frames], [truth.frames[i].depth for i in index],
                                 scale=poses["alignment_scale"])
    result = {"frames": len(truth.frames), "keyframes": est.estimated["keyframes"],
              "registered": est.estimated["registered"] / est.estimated["keyframes"], **poses, **depth,
              "abs_rel_scale_aligned": depth_aligned["abs_rel"], "seconds_wall": wall, "seconds_cpu": cpu,
              "steps_s": est.estimated["timings_s"], "scale_source": est.estimated["scale"]["source"]}
    if gt is not None:
        aligned = aligned_to_truth(est, truth, index)
        true_rgbd = replace(truth, frames=[truth.frames[i] for i in index])
        for label, capture in (("estimated", aligned), ("rgbd", true_rgbd)):
            folder = with_ground_truth(capture, gt, index, workdir / f"{label}_capture")
            result.update({f"{k}_{label}": v for k, v in scene_scores(folder, workdir / f"{label}_scene",
                                                                      texture_size).items()})
    return result


def aligned_to_truth(est, truth, index: list[int]):
    """``est`` moved into the truth's world by the Sim(3) that best maps its camera path onto the true one."""
    s, R, t = umeyama(np.stack([f.T_world_cam[:3, 3] for f in est.frames]),
                      np.stack([truth.frames[i].T_world_cam[:3, 3] for i in index]))
    frames = []
    for f in est.frames:
        T = np.eye(4)
        T[:3, :3] = R @ f.T_world_cam[:3, :3]
        T[:3, 3] = s * R @ f.T_world_cam[:3, 3] + t
        frames.append(replace(f, T_world_cam=T, depth=(f.depth * s).astype(np.float32)))
    return replace(est, frames=frames, up=np.array([0.0, 0.0, 1.0]), leveling_rotation=np.eye(3),
                   leveling_translation=np.zeros(3), estimated=None, gt_dir=None)


def with_ground_truth(capture, gt, index: list[int], folder: Path) -> Path:
    """``capture`` (keyframes ``index`` of a benchmark room) written with the room's gt/, its instance images
    renumbered to the written frames (gt/instances/000000.png is frame 0 of the copy)."""
    import shutil

    from backend.capture.ground_truth import write_instance_image
    from backend.capture.writer import write_capture

    out = write_capture(replace(capture, gt_dir=None, estimated=None), folder, copy_gt=False)
    shutil.copytree(gt.gt_dir, out / "gt", ignore=shutil.ignore_patterns("instances"))
    (out / "gt" / "instances").mkdir()
    for k, i in enumerate(index):
        write_instance_image(out / "gt" / "instances" / f"{k:06d}.png", gt.instances(i))
    meta = json.loads((out / "gt" / "scene_gt.json").read_text())
    if meta.get("cameras"):
        meta["cameras"] = [meta["cameras"][i] for i in index]
    (out / "gt" / "scene_gt.json").write_text(json.dumps(meta))
    return out


def scene_scores(capture_dir: Path, scene_dir: Path, texture_size: int) -> dict:
    """Perception AP25 (our perception) and reconstruction Chamfer with ground-truth perception, in cm."""
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.capture.types import CaptureConfig
    from backend.eval import perception, reconstruction

    capture = read_capture(capture_dir, CaptureConfig(max_frames=0))
    gt = load_ground_truth(capture_dir)
    ap = perception.summarise([perception.evaluate_scene(capture, gt, perception.run_ours(capture),
                                                         capture_dir.name)])
    reconstruction.reconstruct_benchmark(capture_dir, scene_dir, True, texture_size)
    recon = reconstruction.summarise([reconstruction.evaluate_scene(capture_dir, scene_dir)])
    return {"AP25": ap["AP25"], "chamfer_gt_perception_cm": recon["chamfer_cm"],
            "objects_matched": recon["objects matched"], "objects_gt": recon["objects in GT"]}


def _scored(name: str, evaluate, *args) -> dict:
    """``evaluate(*args)``'s scores printed as a row, or the refusal it met (a failed capture is a result too)."""
    from backend.errors import Fire3DError

    try:
        result = evaluate(*args)
    except Fire3DError as exc:
        print(f"{name:<28} refused: {exc}", flush=True)
        return {"error": str(exc)}
    print(_row(name, result), flush=True)
    return result


def _row(name: str, r: dict) -> str:
    obj = r.get("completeness_objects")
    return (f"{name:<28} {r['registered'] * 100:5.1f} % {r['ate_cm']:7.2f} {r['scale_error_pct']:7.1f} "
            f"{r['abs_rel']:7.3f} {r['abs_rel_scale_aligned']:7.3f} {r['delta1']:6.3f} {r['completeness'] * 100:6.1f} "
            f"{'' if obj is None else f'{obj * 100:6.1f}':>6} {r['tilt_deg']:6.2f} {r['floor_cm']:7.1f} "
            f"{r['seconds_wall']:7.1f} {r['seconds_cpu']:7.1f}")


def kitchen_job(photos: Path, settings, scene_dir: Path, preview: Path) -> str:
    """The whole job on a folder of photos without ground truth (the kitchen): how many register,
    what comes out, and a preview picture of the scene saved at ``preview``; a line saying so."""
    from backend.capture.image_io import RGB_SUFFIXES
    from backend.errors import Fire3DError
    from backend.export.preview import render_preview
    from backend.export.scene_writer import read_scene
    from backend.pipeline import run_reconstruction

    if not photos.is_dir():
        return f"kitchen: skipped, {photos} is absent"
    n_photos = sum(1 for p in photos.iterdir() if p.suffix.lower() in RGB_SUFFIXES)
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        run_reconstruction(photos, scene_dir, settings)
    except Fire3DError as e:
        return f"kitchen: {n_photos} photos, the job failed: {e}"
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    manifest = read_scene(scene_dir)
    estimated = manifest.capture.get("estimated", {})
    preview.parent.mkdir(parents=True, exist_ok=True)
    render_preview(scene_dir, preview)
    objects = [e for e in manifest.objects if e.kind == "object"]
    sizes = ", ".join(f"{e.name} {'×'.join(f'{x:.2f}' for x in e.obb.extents)} m"
                      for e in sorted(objects, key=lambda e: -float(np.prod(e.obb.extents)))[:6])
    return (f"kitchen: {estimated.get('registered', '?')} of {n_photos} photos registered; {len(objects)} objects "
            f"(largest: {sizes}); {wall:.1f} s wall, {cpu:.1f} s CPU; preview {preview}")


HEADER = (f"{'capture':<28} {'reg':>7} {'ATEcm':>7} {'scale%':>7} {'AbsRel':>7} {'AR(s)':>7} {'d1':>6} "
          f"{'comp%':>6} {'obj%':>6} {'tilt°':>6} {'floorcm':>7} {'wall s':>7} {'cpu s':>7}")


def run(args: argparse.Namespace) -> int:
    from backend import config as job_config
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.capture.types import CaptureConfig
    from backend.eval.perception import parse_seeds
    from backend.eval.synth import generate_scene
    from backend.settings import read_json_file

    settings = job_config.load_config(read_json_file(args.config_file) if args.config_file else {})
    options = settings.capture
    results: dict[str, dict] = {}
    print(HEADER)
    variants = {"yes": [True], "no": [False], "both": [True, False]}[args.textured]
    with tempfile.TemporaryDirectory(prefix="fire3d-eval-rgb-") as tmp:
        tmp = Path(tmp)
        for seed in parse_seeds(args.seeds):
            for textured in variants:
                name = f"{args.tier}-{seed}-{'textured' if textured else 'plain'}"
                folder = generate_scene(args.tier, seed, tmp / name, args.width, args.height, args.frames,
                                        textured=textured)
                truth = read_capture(folder, CaptureConfig(max_frames=0))  # every rendered frame, as input
                gt = load_ground_truth(folder)
                instances = [gt.instances(i) for i in range(len(truth.frames))]
                results[name] = _scored(name, evaluate_capture, truth, instances, options, tmp / f"{name}-work",
                                        args.poses, gt if args.scene else None, args.texture_size)
        data = Path(args.data) if args.data else Path(__file__).resolve().parents[2].parent / "shared" / "data"
        if args.icl:
            icl = data / "icl_livingroom1"
            truth = read_capture(icl, CaptureConfig(max_frames=args.icl_frames, resize=(320, 240)))
            results["icl_livingroom1"] = _scored("icl_livingroom1 (320x240)", evaluate_capture, truth, None, options,
                                                 tmp / "icl-work")
        if args.kitchen:
            photos = data / "kitchen_rgb_only" / "images"
            print(kitchen_job(photos, settings, tmp / "kitchen-scene", Path(args.kitchen)))
    for name, r in results.items():
        if "error" in r:
            continue
        print(f"{name}: steps (s) " + ", ".join(f"{k} {v:.1f}" for k, v in r["steps_s"].items()))
        if "AP25_rgbd" in r:
            print(f"{name}: AP25 {r['AP25_estimated']:.3f} estimated / {r['AP25_rgbd']:.3f} true RGB-D; "
                  f"Chamfer (GT perception) {r['chamfer_gt_perception_cm_estimated']:.2f} / "
                  f"{r['chamfer_gt_perception_cm_rgbd']:.2f} cm; matched {r['objects_matched_estimated']:.0f} / "
                  f"{r['objects_matched_rgbd']:.0f} of {r['objects_gt_rgbd']:.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0
