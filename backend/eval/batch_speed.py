"""``python -m backend.eval.batch_speed -o WORK [--clips 8]``: one batch three ways, timed and compared.

Generates ``--clips`` small benchmark rooms (``backend.eval.synth``), then reconstructs all of them
with ground-truth perception one at a time (``--workers 1``), in two worker processes
(``--workers 2``) and as Ray tasks on a local Ray started here with two CPUs (``--ray``), each
into its own folder. Prints wall time, clips per minute, the clips' own wall and CPU seconds, the
overhead per clip (time a worker slot or Ray CPU held no clip: wall × slots − clip seconds, per
clip) and whether every scene folder is identical byte for byte to the one-at-a-time run's,
scene.json's timings aside.
"""

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--output", required=True, help="work folder (clips and the three batches' outputs)")
    p.add_argument("--clips", type=int, default=8)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--size", default="160x120", help="clip resolution WxH")
    args = p.parse_args(argv)

    from backend.batch import Clip, run_batch, scene_files
    from backend.config import load_config
    from backend.eval.synth import GENERATOR_VERSION, generate_scene
    from backend.settings import to_dict

    work = Path(args.output)
    width, height = (int(v) for v in args.size.split("x"))
    clips = []
    for seed in range(args.clips):
        folder = work / f"clips_g{GENERATOR_VERSION}" / f"room_{seed:02d}"
        if not (folder / "capture.json").is_file():
            generate_scene("sparse", seed, folder, width=width, height=height, n_frames=args.frames, n_objects=3)
        clips.append(Clip(folder.name, folder))
    config = to_dict(load_config({"perception": {"engine": "ground_truth"}, "texture_size": 512}))

    runs = {}
    for label, kwargs in (("one at a time", {"workers": 1}), ("--workers 2", {"workers": 2}),
                          ("--ray (local, 2 CPUs)", {"ray_address": "auto"})):
        out = work / label.split()[0].strip("-").replace(" ", "_")
        shutil.rmtree(out, ignore_errors=True)
        ray_dir = None
        if "ray_address" in kwargs:
            import ray

            ray_dir = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
            start = time.perf_counter()
            ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 1024 * 1024, _temp_dir=ray_dir,
                     log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parents[2])}})
            print(f"ray.init: {time.perf_counter() - start:.1f} s (not counted below)")
        start = time.perf_counter()
        results = run_batch(clips, out, config, **kwargs)
        wall = time.perf_counter() - start
        if ray_dir:
            ray.shutdown()
            shutil.rmtree(ray_dir, ignore_errors=True)
        failed = [r.clip for r in results if r.status != "done"]
        runs[label] = (out, wall, sum(r.seconds for r in results), sum(r.cpu_s for r in results), failed,
                       kwargs.get("workers", 2))

    base_out = runs["one at a time"][0]
    print(f"{len(clips)} clips {args.size}, {args.frames} frames, 3 objects each, ground-truth perception, "
          "512² textures")
    print(f"{'run':<24}{'wall s':>8}{'clips/min':>11}{'clip wall s':>13}{'clip CPU s':>12}{'idle s/clip':>13}"
          f"{'same bytes':>12}")
    for label, (out, wall, clip_s, cpu_s, failed, slots) in runs.items():
        same = all(scene_files(out / c.name) == scene_files(base_out / c.name) for c in clips)
        # the time a slot (worker or Ray CPU) held no clip: start-up, scheduling, hand-over, the tail
        idle = (wall * slots - clip_s) / len(clips)
        print(f"{label:<24}{wall:8.1f}{60 * len(clips) / wall:11.2f}{clip_s:13.1f}{cpu_s:12.1f}{idle:13.2f}"
              f"{'yes' if same else 'NO':>12}" + (f"  failed: {failed}" if failed else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
