"""Many clips, one job each: ``OUT_ROOT/<name>/`` per clip, in worker processes or as Ray tasks.

Every clip goes through :func:`backend.pipeline.run_reconstruction` with the same configuration,
so a batch scene folder is the one ``python -m backend reconstruct`` would write. A batch is

- **resumable**: a clip whose ``OUT_ROOT/<name>/scene.json`` exists is skipped; a stale
  ``.NAME.partial-*`` folder (left by a killed process) is removed and the clip redone;
- **isolated**: a clip that fails (bad input, a bug, even a worker process that dies) is reported
  with its message, and the others go on;
- **reported**: a summary (clip, objects, seconds, status) is printed and written to
  ``OUT_ROOT/batch_summary.json``.

Locally each of ``workers`` processes runs one clip at a time (the OpenMP/torch threads of the
machine's cores shared out between them). On Ray each clip is one task of one CPU on an existing
cluster; the cluster's nodes must see the clips and ``OUT_ROOT`` at the same paths (a shared
filesystem) and have the backend environment.
"""

import glob
import json
import multiprocessing
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass
from multiprocessing.connection import wait
from pathlib import Path

from backend.errors import Fire3DError

SUMMARY_NAME = "batch_summary.json"


@dataclass
class Clip:
    """One input of the batch and the name of its scene folder under OUT_ROOT."""

    name: str
    path: Path


@dataclass
class ClipResult:
    """One row of the summary."""

    clip: str
    """The clip's name (its scene folder under OUT_ROOT)."""
    input: str
    status: str
    """``done``, ``skipped`` (finished by an earlier run) or ``failed``."""
    objects: int | None = None
    """Objects in the scene (background not counted); None when it failed."""
    seconds: float = 0.0
    """Wall time of this clip's reconstruction (0 when skipped)."""
    cpu_s: float = 0.0
    """CPU time its worker process spent on it, all threads (0 when skipped)."""
    message: str = ""
    """Why it failed."""


def clips_from(paths: list[str], list_file: str | None = None) -> list[Clip]:
    """The batch's clips: ``paths`` then the lines of ``list_file`` (one path a line; blank lines and
    ``#`` comments skipped; relative paths are relative to the list file's folder). A clip's name is
    its folder's name (a file's name without its suffix); names must be unique."""
    given = [Path(p) for p in paths]
    if list_file:
        try:
            lines = Path(list_file).read_text().splitlines()
        except OSError as exc:
            raise Fire3DError(f"{list_file} cannot be read ({exc.strerror}): give a text file with one clip "
                              "path a line.") from None
        base = Path(list_file).parent
        given += [base / line.strip() for line in lines if line.strip() and not line.strip().startswith("#")]
    if not given:
        raise Fire3DError("no clips given: name capture folders or videos, or a --list file of them.")
    clips, by_name = [], {}
    for path in given:
        name = path.name if path.is_dir() else path.stem
        if name in by_name:
            raise Fire3DError(f"{by_name[name]} and {path} would both be written to <OUT_ROOT>/{name}: "
                              "give the clips distinct folder names.")
        by_name[name] = path
        clips.append(Clip(name, path))
    return clips


def scene_files(folder: Path) -> dict[str, bytes]:
    """Every file of a scene folder by relative path, scene.json without its timings: what must be equal,
    byte for byte, whichever way (one at a time, worker processes, Ray) a clip was reconstructed."""
    files = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file():
            data = path.read_bytes()
            if path.name == "scene.json":
                scene = json.loads(data)
                scene.pop("timings_s")
                data = json.dumps(scene, sort_keys=True).encode()
            files[str(path.relative_to(folder))] = data
    return files


def _object_count(scene_json: Path) -> int | None:
    try:
        return sum(1 for o in json.loads(scene_json.read_text())["objects"] if o.get("kind") == "object")
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _remove_partials(out_root: Path, name: str) -> None:
    """Remove the ``.NAME.partial-*`` folders a killed reconstruction of clip ``name`` left."""
    for stale in out_root.glob(f".{glob.escape(name)}.partial-*"):  # a name may hold [ ] * ?
        shutil.rmtree(stale, ignore_errors=True)


def plan(clips: list[Clip], out_root: Path) -> tuple[list[Clip], list[ClipResult]]:
    """The clips still to do and the results of those finished by an earlier run; stale partial
    folders of the clips to do are removed."""
    todo, skipped = [], []
    for clip in clips:
        scene_json = out_root / clip.name / "scene.json"
        if scene_json.is_file():
            skipped.append(ClipResult(clip.name, str(clip.path), "skipped", _object_count(scene_json)))
            continue
        _remove_partials(out_root, clip.name)
        todo.append(clip)
    return todo, skipped


def reconstruct_clip(clip_path: str, target: str, config: dict, progress=None, token=None) -> dict:
    """One clip into ``target`` with the configuration ``config`` (a full nested dict); the result
    fields of :class:`ClipResult` that the worker knows (status, objects, seconds, cpu_s, message)."""
    from backend.config import load_config
    from backend.job import Job
    from backend.pipeline import run_reconstruction

    start, cpu = time.perf_counter(), time.process_time()

    def spent() -> dict:
        return {"seconds": time.perf_counter() - start, "cpu_s": time.process_time() - cpu}

    try:
        scene_json = run_reconstruction(clip_path, target, load_config(config), Job(progress, token))
    except Fire3DError as exc:
        return {"status": "failed", "message": str(exc), **spent()}
    except Exception as exc:  # a bug: reported for this clip, with the traceback on stderr
        traceback.print_exc()
        return {"status": "failed", "message": f"internal error: {exc!r}", **spent()}
    return {"status": "done", "objects": _object_count(scene_json), **spent()}


def _worker(conn, threads: int) -> None:
    """A local worker process: clips in from ``conn``, progress and results out, until told to stop."""
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))  # before torch or the native module load
    from backend.job import CancelToken, stop_on_signals

    token = CancelToken()
    try:
        with stop_on_signals(token):
            while (task := conn.recv()) is not None:
                clip_path, target, config = task
                result = reconstruct_clip(clip_path, target, config,
                                          lambda stage, fraction, message: conn.send(("progress", stage, fraction)),
                                          token)
                conn.send(("result", result))
    except (KeyboardInterrupt, EOFError):  # Ctrl-C, SIGTERM or the batch gone: the partial scene is removed
        pass


Events = Callable[[str, str, dict], None]
"""``events(kind, clip name, data)``: ``start`` ({}), ``progress`` ({"stage", "fraction"}) or
``result`` (the :func:`reconstruct_clip` dict)."""


def _run_local(todo: list[Clip], out_root: Path, config: dict, workers: int, events: Events) -> None:
    context = multiprocessing.get_context("spawn")  # no inherited threads or locks; imports once per worker
    threads = max(1, (os.cpu_count() or 1) // workers)
    queue = list(todo)
    running: dict = {}  # process -> (connection, clip or None)

    def start_worker():
        parent, child = context.Pipe()
        process = context.Process(target=_worker, args=(child, threads), daemon=True)
        process.start()
        child.close()
        running[process] = [parent, None]
        return process

    def hand_out(process) -> None:
        """The next clip to this worker, or None (stop) when none is left."""
        conn = running[process][0]
        clip = queue.pop(0) if queue else None
        running[process][1] = clip
        conn.send(None if clip is None else (str(clip.path), str(out_root / clip.name), config))
        if clip is not None:
            events("start", clip.name, {})

    try:
        for _ in range(min(workers, len(queue))):
            hand_out(start_worker())
        while busy := {p: entry for p, entry in running.items() if entry[1] is not None}:
            wait([conn for conn, _ in busy.values()] + [p.sentinel for p in busy])
            for process, entry in busy.items():
                try:
                    while entry[1] is not None and entry[0].poll():
                        kind, *data = entry[0].recv()
                        if kind == "progress":
                            events("progress", entry[1].name, {"stage": data[0], "fraction": data[1]})
                        else:
                            events("result", entry[1].name, data[0])
                            hand_out(process)
                except (EOFError, OSError):  # the worker is gone: handled below
                    pass
                if entry[1] is not None and not process.is_alive():
                    events("result", entry[1].name, {"status": "failed", "message": "the worker process died "
                                                     f"(exit code {process.exitcode}) while reconstructing it"})
                    _remove_partials(out_root, entry[1].name)  # it could not clean up itself
                    entry[0].close()
                    del running[process]
                    if queue:
                        hand_out(start_worker())
    finally:
        for process, (conn, clip) in running.items():
            if process.is_alive():
                process.terminate()  # SIGTERM: the worker's output folder removes its partial scene
            process.join()
            conn.close()
            if clip is not None:  # killed mid-clip before its own clean-up ran (a signal to the whole group)
                _remove_partials(out_root, clip.name)


def _ray_task(clip_path: str, target: str, config: dict) -> dict:
    return reconstruct_clip(clip_path, target, config)


def _connect_ray(address: str):
    """The ray module, connected to the cluster at ``address`` (or to the one this process already started)."""
    try:
        import ray
    except ImportError:
        raise Fire3DError("--ray needs the ray package: run scripts/setup.sh to install requirements/backend.txt.",
                          code="missing_dependency") from None
    if not ray.is_initialized():
        repo = str(Path(__file__).resolve().parents[1])
        try:  # the cluster's workers import the backend from this checkout (same paths on every node)
            ray.init(address=address, runtime_env={"env_vars": {"PYTHONPATH": repo}}, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise Fire3DError(f"cannot connect to a Ray cluster at {address!r} ({exc}): start one with "
                              "`ray start --head`, or give its address (host:port).", code="bad_input") from None
    return ray


def _run_ray(todo: list[Clip], out_root: Path, config: dict, ray, events: Events) -> None:
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    pending = {}
    for clip in todo:
        pending[task.remote(str(clip.path), str(out_root / clip.name), config)] = clip
        events("start", clip.name, {})
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            clip = pending.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayError as exc:  # the task's worker died, or the cluster lost it
                result = {"status": "failed", "message": f"the Ray task failed: {type(exc).__name__}: "
                                                         f"{str(exc).splitlines()[0] if str(exc) else ''}"}
            events("result", clip.name, result)
    except BaseException:  # Ctrl-C or SIGTERM: the cluster must not go on with this batch's clips
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def run_batch(clips: list[Clip], out_root: str | Path, config: dict, *, workers: int = 1,
              ray_address: str | None = None, events: Events | None = None) -> list[ClipResult]:
    """Reconstruct ``clips`` into ``out_root/<name>/`` (see the module docstring); one result per
    clip, in the clips' order, also written to ``out_root/batch_summary.json``."""
    out_root = Path(out_root)
    if out_root.exists() and not out_root.is_dir():
        raise Fire3DError(f"{out_root} is a file: give a folder for the batch's scene folders.", code="bad_output")
    if workers < 1:
        raise Fire3DError(f"--workers must be at least 1, got {workers}.")
    todo, skipped = plan(clips, out_root)
    ray = _connect_ray(ray_address) if ray_address and todo else None
    out_root.mkdir(parents=True, exist_ok=True)
    results = {r.clip: r for r in skipped}
    inputs = {c.name: str(c.path) for c in clips}

    def record(kind: str, name: str, data: dict) -> None:
        if kind == "result":
            results[name] = ClipResult(name, inputs[name], data["status"], data.get("objects"),
                                       float(data.get("seconds", 0.0)), float(data.get("cpu_s", 0.0)),
                                       data.get("message", ""))
        if events is not None:
            events(kind, name, data)

    for result in skipped:  # finished by an earlier run: counted in the overall progress at once
        if events is not None:
            events("result", result.clip, {"status": "skipped"})
    start = time.perf_counter()
    try:
        if ray is not None:
            _run_ray(todo, out_root, config, ray, record)
        elif todo:
            _run_local(todo, out_root, config, workers, record)
    finally:
        ordered = [results[c.name] for c in clips if c.name in results]
        summary = {"format": "fire3d-batch", "version": 1, "out_root": str(out_root.absolute()),
                   "workers": None if ray_address else workers, "ray": ray_address,
                   "wall_s": time.perf_counter() - start, "clips": [asdict(r) for r in ordered]}
        tmp = out_root / f".{SUMMARY_NAME}.partial"
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        os.replace(tmp, out_root / SUMMARY_NAME)
    return ordered


def summary_table(results: list[ClipResult]) -> str:
    """The summary as a plain text table, failures' messages below it."""
    width = max([len("clip")] + [len(r.clip) for r in results])
    lines = [f"{'clip':<{width}}  {'objects':>7}  {'seconds':>8}  status"]
    for r in results:
        objects = "-" if r.objects is None else str(r.objects)
        lines.append(f"{r.clip:<{width}}  {objects:>7}  {r.seconds:8.1f}  {r.status}")
    lines += [f"{r.clip}: {r.message}" for r in results if r.status == "failed"]
    return "\n".join(lines)


class BatchProgress:
    """Overall progress on stderr: one self-overwriting line on a terminal, a line per finished clip otherwise."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream = total, stream
        self.tty = stream.isatty()
        self.finished, self.failed = 0, 0
        self.running: dict[str, str] = {}
        self.start = time.perf_counter()

    def __call__(self, kind: str, name: str, data: dict) -> None:
        if kind == "start":
            self.running[name] = "starting"
        elif kind == "progress":
            self.running[name] = f"{data['stage']} {100 * data['fraction']:.0f}%"
        else:
            self.running.pop(name, None)
            self.finished += 1
            self.failed += data["status"] == "failed"
        head = (f"[{self.finished}/{self.total} clips, {self.failed} failed, "
                f"{time.perf_counter() - self.start:.0f} s]")
        if self.tty:
            line = f"{head} " + ", ".join(f"{n}: {s}" for n, s in self.running.items())
            self.stream.write("\r" + line[:150].ljust(150))
        elif kind == "result":
            self.stream.write(f"{head} {name}: {data['status']}"
                              f"{' (' + data.get('message', '') + ')' if data['status'] == 'failed' else ''}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the progress line (once)."""
        if self.tty:
            self.stream.write("\n")
            self.tty = False
