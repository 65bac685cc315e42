"""Perception benchmark: boxes (AP at 3D IoU 0.25 / 0.5), pixel masks (instance mIoU) and speed,
for our engine and for a naive baseline on the same captures.

AP is class-agnostic VOC all-point AP over yaw boxes, ranked by score, background excluded,
pooled over every scene of a run. A ground-truth object counts when at least one frame saw it.
mIoU: every labelled pixel of every ground-truth frame is back-projected (with the capture's
depth and pose, as perception saw it) and takes the instance of the nearest predicted point
within ``label_radius``; per ground-truth object the best IoU over predicted objects, averaged.
Our engine is scored on what it outputs by default: objects below ``perception.min_score`` never
reach the scene, so they are not ranked either, and precision counts every object that is output
(the baseline has no threshold and outputs every cluster).

``--suite`` scores the tiers (sparse, cluttered, noisy, scan, one_sided) of the dev split (tune
on it) and the test split (designs and seeds never tuned on: synth/designs.py), each next to the
DBSCAN baseline; ``--replica`` adds the hand-labelled Replica office0 scan (replica.py).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend.box_iou import iou_matrix
from backend.geometry import OBB

IOU_THRESHOLDS = (0.25, 0.5)


@dataclass
class Prediction:
    """What is scored: object boxes with scores, and per fused point its object (−1 none/background)."""

    boxes: list[OBB]
    scores: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    """(N,) index into ``boxes`` of the object each point belongs to, −1 for background or none."""
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass
class SceneResult:
    """Per-scene matches, kept so that AP can be pooled over scenes."""

    name: str
    scores: np.ndarray
    true_positive: dict[float, np.ndarray]
    """Per IoU threshold: (P,) bool, in the order of ``scores``."""
    n_gt: int
    object_ious: np.ndarray
    """(G,) best pixel IoU per counted ground-truth object."""
    timings_s: dict[str, float]


# --------------------------------------------------------------------------- metrics


def average_precision(scores: np.ndarray, true_positive: np.ndarray, n_gt: int) -> float:
    """VOC all-point AP: area under the precision envelope over recall, ranked by score."""
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tp = np.asarray(true_positive, dtype=np.float64)[order]
    if len(tp) == 0:
        return 0.0
    tp_cum = np.cumsum(tp)
    recall = tp_cum / n_gt
    precision = tp_cum / np.arange(1, len(tp) + 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    step = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[step + 1] - mrec[step]) * mpre[step + 1]))


def match_boxes(pred: list[OBB], scores: np.ndarray, gt: list[OBB], threshold: float,
                ious: np.ndarray | None = None) -> np.ndarray:
    """Greedy matching by descending score: a prediction is a true positive when its best
    still-unmatched ground-truth box overlaps it by at least ``threshold`` 3D IoU."""
    ious = iou_matrix(pred, gt) if ious is None else ious
    tp = np.zeros(len(pred), bool)
    taken = np.zeros(len(gt), bool)
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        if len(gt) == 0:
            break
        candidates = np.where(taken, -1.0, ious[i])
        j = int(np.argmax(candidates))
        if candidates[j] >= threshold:
            tp[i] = True
            taken[j] = True
    return tp


def pixel_ious(capture, gt, prediction: Prediction, counted: np.ndarray, label_radius: float,
               stride: int = 2) -> np.ndarray:
    """Best IoU per counted ground-truth object of the predicted masks, rendered into the GT frames."""
    from scipy.spatial import cKDTree

    from backend.capture.observations import backproject

    n_pred = len(prediction.boxes)
    values = np.array([o.instance_value for o in gt.objects])[counted]
    if len(values) == 0:
        return np.zeros(0)
    lookup = np.full(max(int(values.max()) + 1, 2), -1)
    lookup[values] = np.arange(len(values))
    tree = cKDTree(prediction.points) if len(prediction.points) else None
    # joint[g, p]: pixels of GT object g (row G = background/other) labelled prediction p (column P = none)
    joint = np.zeros((len(values) + 1, n_pred + 1), np.int64)
    for f, frame in enumerate(capture.frames):
        points, _, pixels = backproject(frame, stride)
        image = _instance_image(gt, frame, f)
        gt_value = image[pixels[:, 1], pixels[:, 0]].astype(np.int64)
        labelled = gt_value > 0
        points, gt_value = points[labelled], gt_value[labelled]
        gt_index = np.where(gt_value < len(lookup), lookup[np.minimum(gt_value, len(lookup) - 1)], -1)
        gt_index[gt_index < 0] = len(values)
        pred_index = np.full(len(points), n_pred)
        if tree is not None and len(points):
            dist, nearest = tree.query(points, distance_upper_bound=label_radius, workers=-1)
            hit = np.isfinite(dist)
            label = prediction.labels[nearest[hit]]
            pred_index[np.nonzero(hit)[0][label >= 0]] = label[label >= 0]
        joint += np.bincount(gt_index * (n_pred + 1) + pred_index,
                             minlength=joint.size).reshape(joint.shape)
    inter = joint[:-1, :-1]
    gt_area = joint[:-1].sum(axis=1, keepdims=True)
    pred_area = joint[:, :-1].sum(axis=0, keepdims=True)
    union = gt_area + pred_area - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return iou.max(axis=1) if n_pred else np.zeros(len(values))


def _instance_image(gt, frame, index: int) -> np.ndarray:
    """A frame's GT instance image: named like its colour image (so subsampled captures still
    match), else by its index."""
    from backend.capture.ground_truth import read_instance_image

    path = gt.gt_dir / "instances" / f"{Path(frame.name).stem}.png"
    return read_instance_image(path) if frame.name and path.is_file() else gt.instances(index)


def evaluate_scene(capture, gt, prediction: Prediction, name: str, label_radius: float = 0.05) -> SceneResult:
    """Match one scene's prediction against its ground truth."""
    counted = np.array([o.extra.get("frames_visible", 1) > 0 for o in gt.objects], bool)
    gt_boxes = [o.obb for o, c in zip(gt.objects, counted, strict=True) if c]
    ious = iou_matrix(prediction.boxes, gt_boxes)
    tps = {t: match_boxes(prediction.boxes, prediction.scores, gt_boxes, t, ious) for t in IOU_THRESHOLDS}
    object_ious = pixel_ious(capture, gt, prediction, counted, label_radius)
    return SceneResult(name, np.asarray(prediction.scores, float), tps, len(gt_boxes), object_ious,
                       prediction.timings_s)


def summarise(results: list[SceneResult]) -> dict[str, float]:
    """Pooled AP per threshold, mIoU, precision and recall (at IoU 0.25), mean seconds per stage."""
    out: dict[str, float] = {}
    n_gt = sum(r.n_gt for r in results)
    scores = np.concatenate([r.scores for r in results]) if results else np.zeros(0)
    for t in IOU_THRESHOLDS:
        tp = np.concatenate([r.true_positive[t] for r in results]) if results else np.zeros(0, bool)
        out[f"AP{int(t * 100)}"] = average_precision(scores, tp, n_gt)
    tp = np.concatenate([r.true_positive[0.25] for r in results]) if results else np.zeros(0, bool)
    out["precision"] = float(tp.sum() / len(tp)) if len(tp) else float("nan")
    out["recall"] = float(tp.sum() / n_gt) if n_gt else float("nan")
    ious = np.concatenate([r.object_ious for r in results]) if results else np.zeros(0)
    out["mIoU"] = float(ious.mean()) if len(ious) else float("nan")
    stages = sorted({k for r in results for k in r.timings_s})
    for k in stages:
        out[f"s_{k}"] = float(np.mean([r.timings_s.get(k, 0.0) for r in results]))
    return out


# --------------------------------------------------------------------------- engines


def prediction_from_instances(instances) -> Prediction:
    objects = instances.objects
    labels = np.full(len(instances.points), -1)
    for k, obj in enumerate(objects):
        labels[obj.point_indices] = k
    return Prediction([o.obb for o in objects], np.array([o.score for o in objects]), instances.points, labels,
                      dict(instances.timings_s))


def run_ours(capture) -> Prediction:
    from backend.perception import perceive

    return prediction_from_instances(perceive(capture))


def run_baseline(capture, voxel_size: float = 0.02) -> Prediction:
    """What a user would write by hand with Open3D: fuse, remove the floor and walls with RANSAC,
    cluster the rest with DBSCAN, box each cluster (minimum-area footprint × height range)."""
    import open3d as o3d

    from backend.capture.observations import fuse_point_cloud
    from backend.perception.boxes import fit_yaw_box

    timings = {}
    t = time.perf_counter()
    cloud = fuse_point_cloud(capture, voxel_size, 2)
    points = cloud.points
    timings["fusion"] = time.perf_counter() - t
    t = time.perf_counter()
    o3d.utility.random.seed(0)
    rest = np.arange(len(points))
    pcd = o3d.geometry.PointCloud()
    for _ in range(6):  # floor, ceiling and up to four walls
        if len(rest) < 100:
            break
        pcd.points = o3d.utility.Vector3dVector(points[rest])
        plane, inliers = pcd.segment_plane(0.03, 3, 100)
        big = len(inliers) > 0.05 * len(points)
        upright = abs(plane[2]) > 0.9 or abs(plane[2]) < 0.1
        if not (big and upright):
            break
        rest = np.delete(rest, inliers)
    pcd.points = o3d.utility.Vector3dVector(points[rest])
    clusters = np.asarray(pcd.cluster_dbscan(eps=2.5 * voxel_size, min_points=10)) if len(rest) else np.zeros(0, int)
    timings["clustering"] = time.perf_counter() - t
    t = time.perf_counter()
    labels = np.full(len(points), -1)
    boxes, scores = [], []
    for k in range(int(clusters.max(initial=-1)) + 1):
        index = rest[clusters == k]
        if len(index) < 40:
            continue
        labels[index] = len(boxes)
        boxes.append(fit_yaw_box(points[index], trim=0.0))
        scores.append(len(index))
    scores = np.array(scores, float) / max(max(scores, default=1), 1)
    timings["boxes"] = time.perf_counter() - t
    timings["total"] = sum(timings.values())
    return Prediction(boxes, scores, points, labels, timings)


ENGINES = {"ours": run_ours, "baseline": run_baseline}


# --------------------------------------------------------------------------- runners


def prediction_from_scene(scene_dir: str | Path) -> Prediction:
    """Read what ``python -m backend perceive`` wrote: boxes and scores from scene.json, point
    masks from instances.npz."""
    import json

    from backend.errors import Fire3DError

    scene_dir = Path(scene_dir)
    npz_path = scene_dir / "instances.npz"
    if not npz_path.is_file():
        raise Fire3DError(f"{npz_path} is missing: --scene must be a folder written by python -m backend perceive.")
    scene = json.loads((scene_dir / "scene.json").read_text())
    data = np.load(npz_path)
    ids = [str(i) for i in data["ids"]]
    objects = {o["id"]: o for o in scene["objects"] if o["kind"] == "object"}
    order = [i for i in ids if i in objects]
    boxes = [OBB.from_json(objects[i]["obb"]) for i in order]
    scores = np.array([objects[i].get("confidence", 1.0) for i in order], float)
    remap = np.array([order.index(i) if i in objects else -1 for i in ids] + [-1])
    point_instance = data["instance"]  # index into ids, −1 none
    labels = remap[np.where(point_instance >= 0, point_instance, len(ids))]
    return Prediction(boxes, scores, data["points"].astype(np.float64), labels,
                      {k: float(v) for k, v in scene.get("timings_s", {}).items()})


def benchmark_captures(tiers: list[str], seeds: list[int], width: int, height: int, frames: int,
                       cache_dir: Path, split: str = "dev") -> dict[str, list[Path]]:
    """Benchmark captures per tier of one split, generated into ``cache_dir`` once and reused.

    ``seeds`` count from the split's first seed (dev 0, test 1000: synth.designs.SPLITS). Folder names carry
    the generator version, so a cache filled by an older generator is regenerated, not reused."""
    from backend.eval.synth import GENERATOR_VERSION, generate_scene
    from backend.eval.synth.designs import SPLITS

    first = SPLITS[split].seeds.start
    out: dict[str, list[Path]] = {}
    for tier in tiers:
        out[tier] = []
        for seed in seeds:
            path = cache_dir / f"{tier}_s{first + seed}_{width}x{height}_f{frames}_g{GENERATOR_VERSION}"
            if not (path / "capture.json").is_file():
                generate_scene(tier, first + seed, path, width=width, height=height, n_frames=frames)
            out[tier].append(path)
    return out


def evaluate_captures(paths: list[Path], engines: list[str],
                      pictures: Path | None = None) -> dict[str, list[SceneResult]]:
    """Run each engine on each capture and match against its ground truth."""
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.errors import Fire3DError

    results: dict[str, list[SceneResult]] = {e: [] for e in engines}
    for path in paths:
        try:
            capture = read_capture(path)
            gt = load_ground_truth(path)
        except Fire3DError as exc:  # one broken benchmark capture must not sink the whole run
            print(f"{path.name:<32} skipped: {exc}")
            continue
        for engine in engines:
            if engine == "ours" and pictures is not None:
                from backend.perception import perceive
                from backend.perception.topdown import draw_topdown

                instances = perceive(capture)
                pictures.mkdir(parents=True, exist_ok=True)
                draw_topdown(instances, pictures / f"{path.name}.png", [o.obb for o in gt.objects])
                prediction = prediction_from_instances(instances)
            else:
                prediction = ENGINES[engine](capture)
            results[engine].append(evaluate_scene(capture, gt, prediction, path.name))
    return results


def format_table(rows: dict[str, dict[str, dict[str, float]]]) -> str:
    """``rows[tier][engine]`` summaries as one text table, ours vs baseline side by side."""
    metrics = ["AP25", "AP50", "mIoU", "precision", "recall"]
    header = f"{'tier':<10}" + "".join(f"{m:>18}" for m in metrics) + f"{'s/scene':>18}"
    lines = [header, f"{'':<10}" + "".join(f"{'ours / base':>18}" for _ in metrics + ['s'])]
    for tier, by_engine in rows.items():
        ours, base = by_engine.get("ours", {}), by_engine.get("baseline", {})
        cells = []
        for m in metrics + ["s_total"]:
            a, b = ours.get(m, float("nan")), base.get(m, float("nan"))
            cells.append(f"{a:8.3f} / {b:6.3f}" if m != "s_total" else f"{a:8.2f} / {b:6.2f}")
        lines.append(f"{tier:<10}" + "".join(f"{c:>18}" for c in cells))
    return "\n".join(lines)


def format_stages(summary: dict[str, float]) -> str:
    return "  ".join(f"{k[2:]} {v:.3f}" for k, v in summary.items() if k.startswith("s_"))


def format_scene(result: SceneResult) -> str:
    ap = {t: average_precision(result.scores, result.true_positive[t], result.n_gt) for t in IOU_THRESHOLDS}
    miou = result.object_ious.mean() if len(result.object_ious) else float("nan")
    return (f"{result.name:<32} gt {result.n_gt:3d} pred {len(result.scores):3d} "
            f"AP25 {ap[0.25]:.3f} AP50 {ap[0.5]:.3f} mIoU {miou:.3f}")


def parse_seeds(text: str) -> list[int]:
    """``0-11`` or ``0,3,5`` or ``7``."""
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            lo, hi = part.split("-")
            out.extend(range(int(lo), int(hi) + 1))
        elif part:
            out.append(int(part))
    return out


def speed(path: str, max_frames: int | None, resize, repeats: int = 2) -> str:
    """One line of per-stage seconds (best of ``repeats``) of fusion + perception on a capture,
    with the process CPU seconds beside the wall-clock ones (they differ on a busy machine)."""
    from backend.capture import read_capture
    from backend.capture.types import CaptureConfig
    from backend.perception import perceive

    capture = read_capture(path, CaptureConfig(max_frames=max_frames, resize=resize))
    best = None
    for _ in range(repeats):
        cpu, wall = time.process_time(), time.perf_counter()
        instances = perceive(capture)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        if best is None or wall < best[0]:
            best = (wall, cpu, instances)
    wall, cpu, instances = best
    frame = capture.frames[0]
    stages = "  ".join(f"{k} {v:.3f}" for k, v in instances.timings_s.items())
    return (f"{Path(path).name} {len(capture.frames)} frames {frame.width}x{frame.height}: "
            f"{len(instances.points)} points, {len(instances.objects)} objects, wall {wall:.2f} s, "
            f"cpu {cpu:.2f} s | {stages}")


def add_arguments(p) -> None:
    from backend.settings import parse_size

    p.add_argument("--capture", help="benchmark capture folder (with gt/) to score one scene")
    p.add_argument("--speed", nargs="+", metavar="CAPTURE",
                   help="time fusion + perception per stage on these captures (any readable format)")
    p.add_argument("--max-frames", type=int, help="with --speed: keep at most this many frames")
    p.add_argument("--resize", type=parse_size, help="with --speed: WIDTH or WIDTHxHEIGHT")
    p.add_argument("--scene", help="scene folder written by python -m backend perceive for --capture; "
                                   "without it perception runs here")
    p.add_argument("--suite", action="store_true", help="generate and score benchmark scenes per tier")
    p.add_argument("--tiers", nargs="+", default=["sparse", "cluttered", "noisy", "scan", "one_sided"],
                   help="benchmark tiers")
    p.add_argument("--splits", nargs="+", choices=("dev", "test"), default=["dev", "test"],
                   help="design splits to score (tune on dev, report test)")
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-3"),
                   help="seeds counted from each split's first (dev 0, test 1000): 0-3, 0,3,5 or 7")
    p.add_argument("--replica", nargs="?", const="", metavar="MESH",
                   help="also score posed RGB-D loops rendered from the hand-labelled Replica office0 mesh "
                        "(default path: the shared data folder's)")
    p.add_argument("--width", type=int, default=320, help="frame width of generated scenes")
    p.add_argument("--height", type=int, default=240, help="frame height of generated scenes")
    p.add_argument("--frames", type=int, default=60, help="frames per generated scene")
    p.add_argument("--cache", default="build/perception_bench", help="folder generated scenes are kept in")
    p.add_argument("--no-baseline", action="store_true", help="skip the DBSCAN baseline")
    p.add_argument("--pictures", help="write a top-down picture per scene (ours, GT boxes in white) here")


def run(args) -> int:
    from backend.errors import Fire3DError

    if args.speed:
        for path in args.speed:
            print(speed(path, args.max_frames, args.resize))
        return 0
    engines = ["ours"] + ([] if args.no_baseline else ["baseline"])
    pictures = Path(args.pictures) if args.pictures else None
    if args.suite or args.replica is not None:
        tables = []
        for split in args.splits if args.suite else []:
            captures = benchmark_captures(args.tiers, args.seeds, args.width, args.height, args.frames,
                                          Path(args.cache), split)
            tables.append(f"{split} split ({len(args.seeds)} seeds per tier, {args.frames} frames "
                          f"{args.width}x{args.height})\n" + score_tiers(captures, engines, pictures))
        if args.replica is not None:
            from backend.eval.replica import replica_captures

            captures = {"replica": replica_captures(args.replica or None, Path(args.cache) / "replica",
                                                    args.width, args.height, args.frames)}
            tables.append("Replica office0 (hand-labelled real scan)\n" + score_tiers(captures, engines, pictures))
        print("\n\n".join(tables))
        return 0
    if args.capture:
        captures = {Path(args.capture).name: [Path(args.capture)]}
    else:
        raise Fire3DError("say what to score: --capture DIR [--scene OUT], --suite, or --speed CAPTURE ...")
    if not args.scene:
        print(score_tiers(captures, engines, pictures))
        return 0
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth

    path = next(iter(captures.values()))[0]
    results = {"ours": [evaluate_scene(read_capture(path), load_ground_truth(path),
                                       prediction_from_scene(args.scene), path.name)]}
    if "baseline" in engines:
        results.update(evaluate_captures([path], ["baseline"]))
    print(format_scene(results["ours"][0]))
    print(format_table({path.name: {e: summarise(rs) for e, rs in results.items()}}))
    return 0


def score_tiers(captures: dict[str, list[Path]], engines: list[str], pictures: Path | None) -> str:
    """Score every tier's captures with each engine, printing a line per scene; the table of tiers."""
    rows = {}
    for tier, paths in captures.items():
        results = evaluate_captures(paths, engines, pictures)
        for r in results["ours"]:
            print(format_scene(r), flush=True)
        rows[tier] = {e: summarise(rs) for e, rs in results.items()}
        for e in engines:
            print(f"  {tier} {e} seconds per stage: {format_stages(rows[tier][e])}")
    return format_table(rows)
