"""``python -m backend.server``: the backend side of the Blender protocol (DESIGN.md).

Reads one JSON object per line on stdin and answers one JSON object per line on stdout.
Ops: ``reconstruct`` (id, input, output, options; optional ``overwrite``), ``cancel`` (id),
``continue`` (id: go on after a capture check that waits), ``ping`` / ``version`` (interpreter,
library versions and compute device), ``shutdown``.

A reconstruction runs in a worker thread and streams ``started`` (``partial``: the temporary
folder the job writes into, so a client can remove it should this process die), ``progress``,
``check`` (the capture check's ``report`` and ``picture``; with ``waiting`` true the job waits for
``continue`` or ``cancel``: options ``capture.check = "ask"`` and a problem found), ``object`` (with
``files``: the absolute paths of the entry's GLBs, complete when the event is sent), then ``done``
or ``error``. The output folder follows :mod:`backend.output`: checked
before the job starts, filled in a temporary sibling, renamed into place only when complete.

Every line gets an answer or is ignored with a logged reason; no input makes the server exit.
SIGTERM, SIGHUP, SIGINT or stdin closing cancel the running job, wait for it to remove its temporary
folder, and exit (128 + the signal's number; 0 for stdin). SIGINT counts: Blender starts the server in
Blender's process group, so a Ctrl-C on ``blender -b`` reaches it too. A signal that was ignored when
the server started (``nohup``) stays ignored.

Stdout carries protocol lines only: at start-up the real stdout file descriptor is kept for
the protocol and descriptor 1 (and ``sys.stdout``) is pointed at stderr, so prints from any
library, Python or C, end up in stderr where the client keeps a tail for error messages.
"""

import importlib
import importlib.metadata
import json
import os
import platform
import signal
import sys
import threading
import traceback
from pathlib import Path

from backend.errors import Cancelled, Fire3DError
from backend.job import STOP_SIGNALS, CancelToken, Job, not_ignored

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


MAX_LINE_BYTES = 1 << 20
"""Longer lines are refused unread: no real request comes near it."""


def _valid_id(job_id) -> bool:
    return job_id is None or (isinstance(job_id, (int, str)) and not isinstance(job_id, bool))


class ServerJob:
    """One reconstruction: a worker thread that reports through ``writer``."""

    def __init__(self, job_id, input_path: str, output: Path, config, overwrite: bool, writer: ProtocolWriter):
        self.id = job_id
        self.input_path = input_path
        self.output = output
        self.config = config
        self.overwrite = overwrite
        self.writer = writer
        self.token = CancelToken()
        self.go_on = threading.Event()
        """Set by ``continue`` (and by ``cancel``, which also sets the token) while a check waits."""
        self.ended = threading.Event()
        """Set just before the final ``done`` / ``error`` is sent: by then the job has cleaned up, so a
        client may start the next one at once (the thread itself ends a moment later)."""
        self.thread = threading.Thread(target=self._run, name=f"fire3d-job-{job_id}", daemon=True)

    @property
    def running(self) -> bool:
        return self.thread.is_alive() and not self.ended.is_set()

    def _send(self, event: str, **fields) -> None:
        self.writer.send({"id": self.id, "event": event, **fields})

    def _end(self, event: str, **fields) -> None:
        self.ended.set()
        self._send(event, **fields)

    def _run(self) -> None:
        try:
            scene = self._reconstruct()
        except Cancelled as exc:
            self._end("error", code="cancelled", message=str(exc))
        except Fire3DError as exc:
            self._end("error", code=exc.code, message=str(exc))
        except Exception as exc:  # a bug: keep the traceback in stderr, tell the user in one line
            traceback.print_exc(file=sys.stderr)
            self._end("error", code="internal", message=f"internal backend error: {type(exc).__name__}: {exc}")
        else:
            self._end("done", scene=str(scene))

    def _reconstruct(self) -> Path:
        from backend.output import output_folder
        from backend.pipeline import reconstruct_scene

        def progress(stage: str, fraction: float, message: str = "") -> None:
            self._send("progress", stage=stage, fraction=float(fraction), message=message)

        def on_object(entry: dict, files: dict) -> None:
            self._send("object", object=entry, files=files)

        def on_check(report: dict, picture: str, waiting: bool) -> None:
            self._send("check", report=report, picture=picture, waiting=waiting)

        def confirm() -> None:
            self.go_on.wait()
            self.token.check()

        # the token is checked before the rename: a cancel that came in during the last write still wins
        with output_folder(self.output, "scene", overwrite=self.overwrite, inputs=[self.input_path],
                           token=self.token) as partial:
            self._send("started", partial=str(partial), output=str(self.output))
            reconstruct_scene(self.input_path, partial, self.config,
                              Job(progress, self.token, on_object, on_check, confirm))
        return self.output / "scene.json"


class Server:
    def __init__(self, writer: ProtocolWriter):
        self.writer = writer
        self.jobs: dict = {}

    def _error(self, job_id, code: str, message: str) -> None:
        self.writer.send({"id": job_id if _valid_id(job_id) else None, "event": "error", "code": code,
                          "message": message})

    def handle(self, message: dict) -> bool:
        """Answer one message; return False when the server should exit. Never raises."""
        job_id = message.get("id")
        if not _valid_id(job_id):
            self._error(None, "protocol", f"bad message: id must be a number, a string or null, not "
                                          f"{type(job_id).__name__}")
            return True
        op = message.get("op")
        try:
            if op in ("ping", "version"):
                self.writer.send({"id": job_id, "event": "version", **describe_backend()})
            elif op == "reconstruct":
                self._start(message)
            elif op == "cancel":
                job = self.jobs.get(job_id)
                if job is not None and job.running:
                    job.token.cancel()
                    job.go_on.set()
            elif op == "continue":
                job = self.jobs.get(job_id)
                if job is not None and job.running:
                    job.go_on.set()
            elif op == "shutdown":
                self.stop_jobs()
                self.writer.send({"id": job_id, "event": "bye"})
                return False
            else:
                shown = op if isinstance(op, str) and len(op) < 40 else type(op).__name__
                self._error(job_id, "protocol", f"unknown op {shown!r}: use reconstruct, cancel, continue, ping, "
                                                "version or shutdown")
        except Fire3DError as exc:
            self._error(job_id, exc.code, str(exc))
        except Exception as exc:  # a bug while answering: report it, keep serving
            traceback.print_exc(file=sys.stderr)
            self._error(job_id, "internal", f"internal backend error: {type(exc).__name__}: {exc}")
        return True

    def stop_jobs(self, reason: str = "cancelled by the user") -> None:
        """Cancel every running job and wait until each has removed its temporary folder."""
        for job in self.jobs.values():
            job.token.cancel(reason)
            job.go_on.set()
        for job in self.jobs.values():
            job.thread.join()

    def _start(self, message: dict) -> None:
        from backend.config import load_config
        from backend.output import check_output_target

        job_id = message.get("id")
        missing = [key for key in ("id", "input", "output") if key not in message]
        if missing:
            raise Fire3DError(f"reconstruct needs {', '.join(missing)}", code="protocol")
        for key in ("input", "output"):
            if not isinstance(message[key], str) or not message[key]:
                raise Fire3DError(f"reconstruct's {key} must be a path (a non-empty string)", code="protocol")
        if job_id in self.jobs and self.jobs[job_id].running:
            raise Fire3DError(f"job {job_id} is already running; use a new id", code="protocol")
        if any(job.running for job in self.jobs.values()):
            raise Fire3DError("another reconstruction is running; wait for it or cancel it first", code="busy")
        if not Path(message["input"]).exists():
            raise Fire3DError(f"the clip {message['input']} does not exist; choose an existing file or folder")
        options = message.get("options")
        if options is not None and not isinstance(options, dict):
            raise Fire3DError("reconstruct's options must be a JSON object of settings", code="protocol")
        config = load_config(options)
        overwrite = message.get("overwrite", False)
        if not isinstance(overwrite, bool):
            raise Fire3DError("reconstruct's overwrite must be true or false", code="protocol")
        output = check_output_target(message["output"], "scene", overwrite, [message["input"]])
        job = ServerJob(job_id, message["input"], output, config, overwrite, self.writer)
        self.jobs[job_id] = job
        job.thread.start()


def _read_lines(stream):
    """Lines of the binary ``stream`` as text; a line that is not UTF-8 or too long comes as an error string."""
    while True:
        raw = stream.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
            while raw and not raw.endswith(b"\n"):  # skip the rest of the over-long line
                raw = stream.readline(MAX_LINE_BYTES)
            yield ValueError(f"a line longer than {MAX_LINE_BYTES} bytes")
            continue
        try:
            yield raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            yield ValueError(f"not UTF-8 text ({exc.reason} at byte {exc.start})")


def _parse(line: str) -> dict:
    try:
        message = json.loads(line)
    except RecursionError:
        raise ValueError("nested too deeply") from None
    if not isinstance(message, dict):
        raise ValueError(f"not a JSON object but a {type(message).__name__}")
    return message


def main() -> int:
    writer = ProtocolWriter(_claim_stdout())
    server = Server(writer)

    def on_signal(signum, frame):
        raise SystemExit(128 + signum)

    stop_signals = not_ignored((*STOP_SIGNALS, signal.SIGINT))
    for s in stop_signals:
        signal.signal(s, on_signal)
    code = 0
    try:
        for line in _read_lines(sys.stdin.buffer):
            try:
                if isinstance(line, Exception):
                    raise line
                if not line.strip():
                    continue
                message = _parse(line)
            except ValueError as exc:
                print(f"fire3d server: ignored a bad line: {exc}", file=sys.stderr)
                writer.send({"id": None, "event": "error", "code": "protocol", "message": f"bad message: {exc}"})
                continue
            if not server.handle(message):
                return 0
    except SystemExit as exc:  # a stop signal
        code = int(exc.code or 0)
        for s in stop_signals:
            signal.signal(s, signal.SIG_IGN)  # a second signal must not interrupt the clean-up
        server.stop_jobs("the backend was stopped")
        # Every job has cleaned up and said so: skip the interpreter's teardown, which native thread pools
        # and half-imported extension modules can stall or turn into another exit status (as in the CLI).
        sys.stderr.flush()
        os._exit(code)
    # stdin closed (the client went away): stop jobs so no partial folder is left behind
    server.stop_jobs("the client went away")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
