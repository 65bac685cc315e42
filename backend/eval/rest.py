"""``python -m backend eval rest``: do the reconstructed rigid bodies stay put in Blender?

Reconstructs benchmark rooms with the default engines (inferred perception, as a user gets it),
imports each into the real Blender (``fire3d_blender/batch.py --rest-check``) and simulates it;
reports per room how many rigid bodies moved less than 2 cm. A fragment cut off its object (a
chair back floating above its seat) falls and shows here. The target: at least 90 % of every
test-split room's rigid bodies stay put over 120 frames.

    python -m backend eval rest --splits test --seeds 0-3
    python -m backend eval rest --tiers cluttered --seeds 0 --blender /path/to/blender
"""

import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from backend.errors import Fire3DError
from backend.eval.perception import benchmark_captures, parse_seeds
from backend.eval.synth.scene import TIERS

REPO = Path(__file__).resolve().parents[2]
BATCH_SCRIPT = REPO / "fire3d_blender" / "batch.py"
DEFAULT_BLENDER = REPO / "build" / "venv-blender" / "bin" / "python"


def add_arguments(p) -> None:
    p.add_argument("--splits", nargs="+", choices=("dev", "test"), default=["test"],
                   help="design splits (the target is on test)")
    p.add_argument("--tiers", nargs="+", default=list(TIERS), choices=TIERS, help="benchmark tiers")
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-3"),
                   help="seeds counted from each split's first (dev 0, test 1000)")
    p.add_argument("--frames", type=int, default=120, help="frames to simulate (24 fps)")
    p.add_argument("--blender", default=str(DEFAULT_BLENDER),
                   help="a Blender executable (run with -b -P) or a Python with the bpy module "
                        f"(default: {DEFAULT_BLENDER.relative_to(REPO)})")
    p.add_argument("--cache", default="build/perception_bench", help="folder generated captures are kept in")
    p.add_argument("--work-dir", help="where scene folders and .blend files go (default: a temporary folder)")
    p.add_argument("--decomposition", choices=("vhacd", "voxel"), default="vhacd",
                   help="how concave objects that overlap a neighbour get their convex pieces (physics.decomposition)")


def blender_command(blender: str, *args: str) -> list[str]:
    """How to run batch.py: a Python with bpy runs it as a script, Blender itself with -b -P."""
    if Path(blender).name.startswith("python"):
        return [blender, str(BATCH_SCRIPT), "--", *args]
    return [blender, "-b", "-P", str(BATCH_SCRIPT), "--", *args]


def simulate(scenes: list[Path], frames: int, blender: str, work: Path) -> tuple[dict[str, dict[str, float]], float]:
    """Each scene folder's objects' largest movement (metres) over ``frames`` frames in Blender, and
    the movement batch.py counts as staying put."""
    report = work / "rest.json"
    command = blender_command(blender, "--scene", *map(str, scenes), "--output", str(work / "blends"),
                              "--rest-check", str(frames), "--rest-report", str(report))
    result = subprocess.run(command, capture_output=True, text=True,
                            env=dict(os.environ, BLENDER_USER_RESOURCES=str(work / "blender-user")))
    if not report.is_file():
        raise Fire3DError(f"Blender ({blender}) did not run the rest check: {result.stderr.strip()[-2000:]}")
    report = json.loads(report.read_text())
    return report["moved_m"], report["limit_m"]


def run(args) -> int:
    from backend.eval.reconstruction import reconstruct_benchmark

    if not Path(args.blender).exists():
        raise Fire3DError(f"--blender {args.blender} does not exist: run scripts/setup.sh (it makes "
                          "build/venv-blender) or give a Blender executable")
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="fire3d-rest-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for split in args.splits:
        captures = benchmark_captures(args.tiers, args.seeds, 320, 240, 60, Path(args.cache), split)
        for tier, paths in captures.items():
            scenes = []
            for capture in paths:
                scene = work / f"{capture.name}_scene"
                reconstruct_benchmark(capture, scene, gt_perception=False, texture_size=512,
                                      physics={"decomposition": args.decomposition})
                scenes.append(scene)
            moved, limit = simulate(scenes, args.frames, args.blender, work / f"{split}_{tier}")
            for scene in scenes:
                per_object = moved.get(str(scene), {})
                distances = np.array(list(per_object.values()))
                still = int((distances < limit).sum())
                worst = max(per_object.items(), key=lambda item: item[1], default=("-", 0.0))
                rows.append((split, tier, scene.name.removesuffix("_scene"), len(distances), still, worst))
                print(f"{split} {scene.name}: {still}/{len(distances)} rigid bodies moved < {limit * 100:g} cm; most: "
                      f"{worst[0]} {worst[1] * 100:.1f} cm", flush=True)
    print(f"\n{'split':<5} {'tier':<10} {'rooms':>5} {'bodies':>6} {'still':>6} {'share':>6} {'worst room':>10} "
          f"{'rooms >= 90%':>12}")
    for split in args.splits:
        for tier in args.tiers:
            group = [r for r in rows if r[0] == split and r[1] == tier]
            shares = [r[4] / r[3] if r[3] else 1.0 for r in group]
            bodies, still = sum(r[3] for r in group), sum(r[4] for r in group)
            print(f"{split:<5} {tier:<10} {len(group):>5} {bodies:>6} {still:>6} {still / max(bodies, 1):>6.3f} "
                  f"{min(shares, default=1.0):>10.3f} {sum(s >= 0.9 for s in shares):>8}/{len(group)}")
    return 0
