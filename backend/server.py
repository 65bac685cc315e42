"""``python -m backend.server``: the backend side of the Blender protocol (DESIGN.md).

Reads one JSON object per line on stdin and answers one JSON object per line on stdout.
Ops: ``reconstruct`` (id, input, output, options), ``cancel`` (id), ``ping`` / ``version``
(interpreter, library versions and compute device), ``shutdown``.

A reconstruction runs in a worker thread and streams ``progress``, ``object``, ``done`` or
``error`` events. The job writes into a temporary sibling of ``output`` that is renamed into
place only when the scene is complete, so a failed or cancelled job leaves no folder behind.
``object`` events carry ``folder``: the directory the entry's relative paths resolve against
while the job runs (after ``done`` the same paths resolve against ``output``).

Stdout carries protocol lines only: at start-up the real stdout file descriptor is kept for
the protocol and descriptor 1 (and ``sys.stdout``) is pointed at stderr, so prints from any
library, Python or C, end up in stderr where the client keeps a tail for error messages.
"""

import importlib
import importlib.metadata
import json
import os
import platform
import sys
import threading
import traceback
from pathlib import Path

from backend.errors import Cancelled, Fire3DError
from backend.io_utils import atomic_output_dir

PROTOCOL_VERSION = 1


class ProtocolWriter:
    """Writes protocol lines to the saved stdout; safe to call from any thread."""

    def __init__(self, stream):
        self._stream = stream
        self._lock = threading.Lock()

    def send(self, message: dict) -> None:
        line = json.dumps(message, separators=(",", ":"), allow_nan=False)
        with self._lock:
            self._stream.write(line + "\n")
            self._stream.flush()


def _claim_stdout():
    """Keep the real stdout for the protocol; send everything else written to fd 1 to stderr."""
    sys.stdout.flush()
    protocol_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(protocol_fd, "w", encoding="utf-8", buffering=1)


def _package_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def describe_backend() -> dict:
    """Versions of the interpreter and the heavy libraries, and the compute device in use."""
    info = {
        "protocol": PROTOCOL_VERSION,
        "python": platform.python_version(),
        "executable": sys.executable,
        "torch": _package_version("torch"),
        "open3d": _package_version("open3d"),
        "native": None,
        "device": "cpu",
    }
    try:
        native = importlib.import_module("fire3d_native")
        info["native"] = _package_version("fire3d-native") or "unknown"
        info["native_cuda"] = bool(native.cuda_available())
    except ImportError:
        pass
    if info["torch"] is not None:
        import torch

        if torch.cuda.is_available():
            info["device"] = "cuda"
            info["cuda_device"] = torch.cuda.get_device_name(0)
    return info


def _load_pipeline():
    try:
        module = importlib.import_module("backend.pipeline")
    except ModuleNotFoundError as exc:
        if exc.name != "backend.pipeline":
            raise
        raise Fire3DError(
            "this backend has no reconstruction pipeline yet (backend/pipeline.py is missing); "
            "update the FIRE3D extension and run Set up backend again",
            code="not_available",
        ) from None
    return module.reconstruct_scene


class Job:
    """One reconstruction: a worker thread that reports through ``writer``."""

    def __init__(self, job_id, input_path: str, output: str, options: dict, writer: ProtocolWriter):
        self.id = job_id
        self.input_path = input_path
        self.output = Path(output).absolute()
        self.options = options
        self.writer = writer
        self.cancel_requested = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"fire3d-job-{job_id}", daemon=True)

    def _send(self, event: str, **fields) -> None:
        self.writer.send({"id": self.id, "event": event, **fields})

    def _run(self) -> None:
        try:
            scene = self._reconstruct()
        except Cancelled as exc:
            self._send("error", code="cancelled", message=str(exc))
        except Fire3DError as exc:
            self._send("error", code=exc.code, message=str(exc))
        except Exception as exc:  # a bug: keep the traceback in stderr, tell the user in one line
            traceback.print_exc(file=sys.stderr)
            self._send("error", code="internal", message=f"internal backend error: {type(exc).__name__}: {exc}")
        else:
            self._send("done", scene=str(scene))

    def _reconstruct(self) -> Path:
        if not Path(self.input_path).exists():
            raise Fire3DError(f"the clip {self.input_path} does not exist; choose an existing file or folder")
        reconstruct_scene = _load_pipeline()

        def progress(stage: str, fraction: float, message: str = "") -> None:
            if self.cancel_requested.is_set():
                raise Cancelled()
            self._send("progress", stage=stage, fraction=float(fraction), message=message)

        with atomic_output_dir(self.output) as partial:

            def on_object(entry: dict) -> None:
                self._send("object", object=entry, folder=str(partial))

            scene_json = Path(
                reconstruct_scene(
                    self.input_path, partial, dict(self.options), progress, on_object, self.cancel_requested.is_set,
                    atomic=False,  # this job folder is already the temporary one; streamed GLBs land in it
                )
            )
            if self.cancel_requested.is_set():
                raise Cancelled()
            relative = scene_json.absolute().relative_to(partial)
        return self.output / relative


class Server:
    def __init__(self, writer: ProtocolWriter):
        self.writer = writer
        self.jobs: dict = {}

    def handle(self, message: dict) -> bool:
        """Answer one message; return False when the server should exit."""
        op = message.get("op")
        job_id = message.get("id")
        if op in ("ping", "version"):
            self.writer.send({"id": job_id, "event": "version", **describe_backend()})
        elif op == "reconstruct":
            self._start(message)
        elif op == "cancel":
            job = self.jobs.get(job_id)
            if job is not None and job.thread.is_alive():
                job.cancel_requested.set()
        elif op == "shutdown":
            for job in self.jobs.values():
                job.cancel_requested.set()
            for job in self.jobs.values():
                job.thread.join()
            self.writer.send({"id": job_id, "event": "bye"})
            return False
        else:
            self.writer.send({"id": job_id, "event": "error", "code": "protocol", "message": f"unknown op {op!r}"})
        return True

    def _start(self, message: dict) -> None:
        job_id = message.get("id")
        missing = [key for key in ("id", "input", "output") if key not in message]
        if missing:
            self.writer.send(
                {"id": job_id, "event": "error", "code": "protocol", "message": f"reconstruct needs {missing}"}
            )
            return
        if any(job.thread.is_alive() for job in self.jobs.values()):
            self.writer.send(
                {"id": job_id, "event": "error", "code": "busy",
                 "message": "another reconstruction is running; wait for it or cancel it first"}
            )
            return
        job = Job(job_id, str(message["input"]), str(message["output"]), message.get("options") or {}, self.writer)
        self.jobs[job_id] = job
        job.thread.start()


def main() -> int:
    writer = ProtocolWriter(_claim_stdout())
    server = Server(writer)
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        try:
            message = json.loads(line)
            if not isinstance(message, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            writer.send({"id": None, "event": "error", "code": "protocol", "message": f"bad message: {exc}"})
            continue
        if not server.handle(message):
            return 0
    # stdin closed (the client went away): stop jobs so no partial folder is left behind
    for job in server.jobs.values():
        job.cancel_requested.set()
    for job in server.jobs.values():
        job.thread.join()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
