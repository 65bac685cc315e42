"""``python -m backend eval speed``: seconds, CPU seconds and memory of a whole reconstruction.

In one process and one run it reconstructs the demo room (the capture ``scripts/demo.sh``
generates), a 4- and a 40-object room (60 frames 640×480, to show how the cost grows with the
object count) and, when present, the ICL-NUIM living room from the development data, and prints
per stage the wall and CPU seconds, the peak resident memory of each job, object counts and the
per-object costs next to the issue's targets. Each capture is also run through the plain Open3D
pipeline a user would write by hand (fuse, RANSAC planes, DBSCAN, one convex hull per cluster
written as GLB), in the same process, and the ratio is printed.

    python -m backend eval speed                         # captures cached in out/eval-speed
    python -m backend eval speed --device cuda           # native kernels on the GPU (falls back without one)
    python -m backend eval speed --repeat 3              # each capture 3 times, the fastest run reported

Wall-clock figures depend on what else the machine runs; CPU seconds (user + system of the whole
process, native threads included, and of the child processes it waited for: the V-HACD
decompositions) are the steadier figure on a shared machine.
"""

import argparse
import ctypes
import gc
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

STAGES = ("capture", "perception", "reconstruction", "meshing", "uv", "baking", "export")
PER_OBJECT_TARGETS_S = {"meshing": 0.05, "uv+baking": 0.1, "export": 0.03}
"""The issue's per-object targets on two cores."""
REAL_CAPTURE = Path(os.environ.get("FIRE3D_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data")
                    ) / "icl_livingroom1"


@dataclass
class Run:
    """One measured job: per-stage wall and CPU seconds, peak memory, object count."""

    name: str
    objects: int = 0
    wall_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    peak_rss_mb: float = 0.0
    baseline_s: float = float("nan")
    baseline_cpu_s: float = float("nan")
    baseline_objects: int = 0


class _PeakRss:
    """Samples this process's resident memory on a thread while a job runs (ru_maxrss only rises, so
    it cannot tell one job of a run from the next)."""

    def __init__(self, interval_s: float = 0.01):
        self.interval_s = interval_s
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._page = os.sysconf("SC_PAGE_SIZE")

    def _sample(self) -> None:
        with open("/proc/self/statm") as f:
            self.peak_bytes = max(self.peak_bytes, int(f.read().split()[1]) * self._page)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def __enter__(self):
        self._sample()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self._sample()


def _release_freed_memory() -> None:
    """Hand the memory earlier jobs freed back to the system (glibc keeps freed blocks in its heap),
    so that a job's peak is its own and not what the jobs before it left resident."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (``os.times``)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class _StageClock:
    """Progress callback that records wall and CPU time at each stage change."""

    def __init__(self):
        self.marks: list[tuple[str, float, float]] = []

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        if not self.marks or self.marks[-1][0] != stage:
            self.marks.append((stage, time.perf_counter(), _cpu_s()))

    def cpu_by_stage(self, end_cpu: float) -> dict[str, float]:
        out = {s: 0.0 for s in STAGES}
        for (stage, _, cpu), nxt in zip(self.marks, [*self.marks[1:], ("end", 0.0, end_cpu)]):
            out[stage] = out.get(stage, 0.0) + nxt[2] - cpu
        return out


def reconstruct_measured(name: str, capture: Path, config, out_dir: Path) -> Run:
    """Reconstruct ``capture`` into ``out_dir`` and measure it."""
    from backend.export.scene_writer import read_scene
    from backend.job import Job
    from backend.pipeline import run_reconstruction

    _release_freed_memory()
    clock = _StageClock()
    start_cpu = _cpu_s()
    with _PeakRss() as rss:
        run_reconstruction(capture, out_dir, config, Job(progress=clock), overwrite=True)
        end_cpu = _cpu_s()
    manifest = read_scene(out_dir)
    run = Run(name, objects=sum(1 for e in manifest.objects if e.kind == "object"),
              peak_rss_mb=rss.peak_bytes / 2**20)
    run.wall_s = {s: float(manifest.timings_s.get(s, 0.0)) for s in STAGES}
    run.wall_s["total"] = float(manifest.timings_s["total"])
    run.cpu_s = clock.cpu_by_stage(end_cpu)
    run.cpu_s["total"] = end_cpu - start_cpu
    return run


def open3d_pipeline(capture_path: Path, capture_config, out_dir: Path, voxel_size: float = 0.02) -> int:
    """The plain pipeline by hand: read and fuse the capture, strip floor and walls with RANSAC,
    cluster the rest with DBSCAN, write one untextured convex hull per cluster as GLB. Returns the
    number of objects written."""
    import open3d as o3d

    from backend.capture import read_capture
    from backend.eval.perception import run_baseline

    prediction = run_baseline(read_capture(capture_path, capture_config), voxel_size)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = 0
    for k in range(len(prediction.boxes)):
        points = prediction.points[prediction.labels == k]
        try:
            hull, _ = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).compute_convex_hull()
        except RuntimeError:
            continue  # a flat cluster has no hull
        hull.compute_vertex_normals()
        o3d.io.write_triangle_mesh(str(out_dir / f"obj_{written:03d}.glb"), hull)
        written += 1
    return written


def _captures(work: Path, include_real: bool) -> list[tuple[str, Path, int]]:
    """(name, capture folder, frames to read: 0 = all) of every capture of the run, generated once."""
    from backend.eval.synth import GENERATOR_VERSION, generate_scene

    work.mkdir(parents=True, exist_ok=True)
    out = []
    demo = work / f"demo_cluttered_s1_g{GENERATOR_VERSION}"  # the version: an older generator's rooms are redone
    if not (demo / "capture.json").is_file():
        print(f"generating the demo room into {demo} ...", flush=True)
        generate_scene("cluttered", 1, demo)
    out.append(("demo room (320x240)", demo, 0))
    for n in (4, 40):
        room = work / f"room_n{n}_640x480_g{GENERATOR_VERSION}"
        if not (room / "capture.json").is_file():
            print(f"generating a {n}-object room into {room} ...", flush=True)
            generate_scene("cluttered", 0, room, width=640, height=480, n_frames=60, n_objects=n)
        out.append((f"{n}-object room (640x480)", room, 0))
    if include_real and REAL_CAPTURE.is_dir():
        out.append(("ICL living room, 60 frames", REAL_CAPTURE, 60))
    elif include_real:
        print(f"(no real capture: {REAL_CAPTURE} is absent)")
    return out


def format_runs(runs: list[Run]) -> str:
    cols = (*STAGES, "total")
    lines = [f"{'scene':<28}{'objects':>8}" + "".join(f"{s[:8]:>14}" for s in cols) + f"{'peak RSS':>10}",
             f"{'':<36}" + "".join(f"{'wall/cpu s':>14}" for _ in cols) + f"{'MB':>10}"]
    for r in runs:
        cells = "".join(f"{r.wall_s.get(s, 0.0):7.2f}/{r.cpu_s.get(s, 0.0):<6.2f}" for s in cols)
        lines.append(f"{r.name:<28}{r.objects:>8}{cells}{r.peak_rss_mb:>10.0f}")
    return "\n".join(lines)


def format_per_object(runs: list[Run]) -> str:
    lines = [f"{'per object (wall / cpu s)':<28}" + "".join(f"{k:>18}" for k in PER_OBJECT_TARGETS_S)]
    lines.append(f"{'target (wall, 2 cores)':<28}" + "".join(f"{v:>18.3f}" for v in PER_OBJECT_TARGETS_S.values()))
    for r in runs:
        n = r.objects + 1  # + the room shell, which goes through the same stages
        cells = []
        for key in PER_OBJECT_TARGETS_S:
            wall, cpu = (sum(table.get(s, 0.0) for s in key.split("+")) / n for table in (r.wall_s, r.cpu_s))
            cells.append(f"{wall:>9.3f}/{cpu:<8.3f}")
        lines.append(f"{r.name:<28}" + "".join(cells))
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--work-dir", default="out/eval-speed",
                   help="where generated captures are cached and scenes written (default out/eval-speed)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="where the native kernels run (cuda falls back to the CPU, with a message, without a GPU)")
    p.add_argument("--no-real", action="store_true", help="skip the real capture from the development data")
    p.add_argument("--no-baseline", action="store_true", help="skip the plain Open3D pipeline")
    p.add_argument("--repeat", type=int, default=1, metavar="K",
                   help="reconstruct each capture K times and report its fastest run (less noise from the "
                        "rest of the machine; default 1)")


def run(args: argparse.Namespace) -> int:
    import fire3d_native

    from backend.config import load_config

    device = args.device
    if device == "cuda" and not fire3d_native.cuda_available():
        reason = ("the native module was built without CUDA (rebuild with FIRE3D_CUDA=ON)"
                  if not fire3d_native.built_with_cuda() else "no CUDA device is visible")
        print(f"--device cuda: {reason}; measuring on the CPU instead.")
        device = "cpu"
    print(f"native kernels on {fire3d_native.resolve_device(device)}, {os.cpu_count()} CPU cores, "
          f"{fire3d_native.get_num_threads()} OpenMP threads")

    work = Path(args.work_dir)
    runs = []
    for name, capture, frames in _captures(work, not args.no_real):
        config = load_config({"device": device, "capture": {"max_frames": frames}})
        tries = [reconstruct_measured(name, capture, config, work / "scenes" / capture.name)
                 for _ in range(max(args.repeat, 1))]
        r = min(tries, key=lambda t: t.wall_s["total"])
        if len(tries) > 1:
            print(f"{name}: totals over {len(tries)} runs "
                  + ", ".join(f"{t.wall_s['total']:.2f}" for t in tries) + " s (the fastest is reported)")
        if not args.no_baseline:
            with tempfile.TemporaryDirectory(prefix="fire3d-open3d-") as tmp:
                t, c = time.perf_counter(), _cpu_s()
                r.baseline_objects = open3d_pipeline(capture, config.capture, Path(tmp))
                r.baseline_s, r.baseline_cpu_s = time.perf_counter() - t, _cpu_s() - c
        runs.append(r)
        print(f"{name}: {r.objects} objects, {r.wall_s['total']:.2f} s wall, {r.cpu_s['total']:.2f} s CPU, "
              f"peak {r.peak_rss_mb:.0f} MB; plain Open3D {r.baseline_s:.2f} s wall, {r.baseline_cpu_s:.2f} s CPU "
              f"({r.baseline_objects} hulls)",
              flush=True)

    print()
    print(format_runs(runs))
    print()
    print(format_per_object(runs))
    print()
    print(f"{'vs plain Open3D':<28}{'ours s':>10}{'Open3D s':>10}{'ratio':>8}"
          f"{'ours CPU s':>12}{'Open3D CPU s':>14}{'ratio':>8}")
    for r in runs:
        print(f"{r.name:<28}{r.wall_s['total']:>10.2f}{r.baseline_s:>10.2f}{r.wall_s['total'] / r.baseline_s:>7.2f}x"
              f"{r.cpu_s['total']:>12.2f}{r.baseline_cpu_s:>14.2f}{r.cpu_s['total'] / r.baseline_cpu_s:>7.2f}x")
    small = next((r for r in runs if r.name.startswith("4-object")), None)
    large = next((r for r in runs if r.name.startswith("40-object")), None)
    if small and large:
        print(f"\nscaling {small.objects} -> {large.objects} objects (x{large.objects / max(small.objects, 1):.1f}): "
              f"wall x{large.wall_s['total'] / small.wall_s['total']:.2f}, "
              f"CPU x{large.cpu_s['total'] / small.cpu_s['total']:.2f}")
    return 0
