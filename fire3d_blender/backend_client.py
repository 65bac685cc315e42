"""The extension's proxy for the backend process (bpy-free).

``BackendProcess`` starts ``<backend python> -m backend.server`` in the extension folder and
turns its stdout into a queue of events read by a thread, so Blender's main thread can poll
without blocking (modal timer) or block with a timeout (background mode). ``ReconstructionJob``
is one ``reconstruct`` request seen from the client: it turns a backend that died (``exit``) or
went silent for too long into an ``error`` event with the tail of the backend's stderr, and
a cancel that the backend does not honour in time into a killed process. A job that did not
finish leaves no folder behind: the backend renames its temporary folder only on success and
removes it otherwise; when the backend died or was killed, the client removes the temporary
folder the backend announced (``started``), and nothing else.
"""

import collections
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from . import protocol

EXTENSION_DIR = Path(__file__).resolve().parent.parent
"""The extension root: the backend package lives in ``backend/`` beside ``fire3d_blender/``."""


class BackendError(Exception):
    """A problem with the backend process itself, worded for the artist."""


def venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if sys.platform == "win32" else "bin/python")


def default_backend_python(extension_dir: Path = EXTENSION_DIR) -> Path | None:
    """The project's backend environment beside the extension (``build/venv-backend``), if it exists."""
    candidate = venv_python(extension_dir / "build" / "venv-backend")
    return candidate if candidate.is_file() else None


class BackendProcess:
    """One running backend server and the events it has sent."""

    def __init__(self, python: str | os.PathLike, extension_dir: Path = EXTENSION_DIR, stderr_lines: int = 40):
        self.python = str(python)
        self.extension_dir = Path(extension_dir)
        self.events: queue.Queue = queue.Queue()
        self._stderr = collections.deque(maxlen=stderr_lines)
        self._process: subprocess.Popen | None = None
        self._send_lock = threading.Lock()
        self._next_id = 0

    def start(self) -> None:
        if self.running:
            return
        if not Path(self.python).is_file():
            raise BackendError(
                f"the backend Python {self.python} does not exist; choose it in Preferences › Add-ons › FIRE3D "
                "or press Set up backend"
            )
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONIOENCODING="utf-8")
        env.pop("PYTHONHOME", None)  # Blender's own Python settings must not leak into the backend
        env.pop("PYTHONPATH", None)
        try:
            self._process = subprocess.Popen(
                [self.python, "-m", "backend.server"],
                cwd=self.extension_dir,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                encoding="utf-8",
                errors="replace",
                bufsize=1,
                env=env,
            )
        except OSError as exc:
            raise BackendError(f"could not start the backend with {self.python}: {exc}") from exc
        stderr_thread = threading.Thread(target=self._read_stderr, args=(self._process,), daemon=True)
        stderr_thread.start()
        threading.Thread(target=self._read_stdout, args=(self._process, stderr_thread), daemon=True).start()

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def new_id(self) -> int:
        self._next_id += 1
        return self._next_id

    def stderr_tail(self) -> str:
        return "\n".join(self._stderr)

    def _read_stderr(self, process: subprocess.Popen) -> None:
        for line in process.stderr:
            self._stderr.append(line.rstrip("\n"))

    def _read_stdout(self, process: subprocess.Popen, stderr_thread: threading.Thread) -> None:
        for line in process.stdout:
            if not line.strip():
                continue
            try:
                self.events.put(protocol.decode(line))
            except protocol.ProtocolError as exc:
                self._stderr.append(f"(stdout) {exc}")
        returncode = process.wait()
        stderr_thread.join(timeout=2.0)
        self.events.put({"id": None, "event": "exit", "returncode": returncode})

    def send(self, message: dict) -> bool:
        """Write one message; False when the process is gone (its ``exit`` event follows)."""
        if not self.running:
            return False
        try:
            with self._send_lock:
                self._process.stdin.write(protocol.encode(message))
                self._process.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            return False
        return True

    def request_version(self, timeout_s: float = 60.0) -> dict:
        """Start the backend if needed and return its ``version`` answer (python, torch, device, ...)."""
        self.start()
        request_id = self.new_id()
        self.send(protocol.version(request_id))
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BackendError(f"the backend did not answer within {timeout_s:.0f} s")
            try:
                event = self.events.get(timeout=remaining)
            except queue.Empty:
                continue
            if event.get("event") == "exit":
                raise BackendError(_crash_message(event["returncode"], self.stderr_tail()))
            if event.get("id") == request_id and event.get("event") in ("version", "error"):
                if event["event"] == "error":
                    raise BackendError(event.get("message", "the backend refused the version request"))
                return event

    def stop(self, grace_s: float = 5.0) -> None:
        """Ask the backend to shut down; kill it if it has not exited after ``grace_s``."""
        if self._process is None:
            return
        self.send(protocol.shutdown(self.new_id()))
        try:
            self._process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self) -> None:
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait()


def _crash_message(returncode: int, stderr_tail: str) -> str:
    message = f"the FIRE3D backend stopped unexpectedly (exit code {returncode})"
    if stderr_tail.strip():
        message += ". Its last output:\n" + stderr_tail.strip()
    return message


class ReconstructionJob:
    """One ``reconstruct`` request; ``poll``/``wait`` return its events in order.

    Events are protocol dicts; the job ends with exactly one ``done`` or ``error`` event
    (``code`` is ``cancelled``, ``backend_crashed``, ``backend_hung``, or the backend's code).
    """

    def __init__(
        self,
        backend: BackendProcess,
        input_path: str | os.PathLike,
        output: str | os.PathLike,
        options: dict,
        hang_timeout_s: float = 600.0,
        cancel_grace_s: float = 10.0,
    ):
        self.backend = backend
        self.input_path = str(input_path)
        self.output = Path(output).absolute()
        self.options = dict(options)
        self.hang_timeout_s = hang_timeout_s
        self.cancel_grace_s = cancel_grace_s
        self.id: int | None = None
        self.partial: Path | None = None
        """The temporary folder the backend announced it writes into (``started``)."""
        self._output_existed = self.output.exists()
        self.waiting = False
        """The backend's capture check found a problem and waits for :meth:`go_on` or :meth:`cancel`;
        the hang timeout does not run meanwhile (a person is deciding)."""
        self.finished = False
        self.final_event: dict | None = None
        self.stage = ""
        self.fraction = 0.0
        self.message = ""
        self._last_event = time.monotonic()
        self._cancel_deadline: float | None = None

    def start(self) -> None:
        self.backend.start()
        self.id = self.backend.new_id()
        self._last_event = time.monotonic()
        self.backend.send(protocol.reconstruct(self.id, self.input_path, str(self.output), self.options))

    @property
    def cancelling(self) -> bool:
        return self._cancel_deadline is not None

    def cancel(self) -> None:
        """Ask the backend to stop; after the grace period the process is killed."""
        if self.finished or self.cancelling:
            return
        self._cancel_deadline = time.monotonic() + self.cancel_grace_s
        self.waiting = False
        self.backend.send(protocol.cancel(self.id))

    def go_on(self) -> None:
        """Let a job that waits after its capture check continue."""
        if self.waiting and not self.finished:
            self.waiting = False
            self._last_event = time.monotonic()
            self.backend.send(protocol.go_on(self.id))

    def poll(self) -> list[dict]:
        """The events that arrived since the last call, without blocking."""
        events = []
        while not self.finished:
            try:
                event = self.backend.events.get_nowait()
            except queue.Empty:
                break
            self._take(event, events)
        self._check_deadlines(events)
        return events

    def wait(self, timeout_s: float) -> list[dict]:
        """Block until at least one event arrives, the job ends, or ``timeout_s`` passes."""
        events = self.poll()
        if events or self.finished:
            return events
        try:
            event = self.backend.events.get(timeout=max(0.0, min(timeout_s, self._seconds_to_deadline())))
        except queue.Empty:
            pass
        else:
            self._take(event, events)
        events.extend(self.poll())
        return events

    def _seconds_to_deadline(self) -> float:
        now = time.monotonic()
        deadlines = [self._last_event + self.hang_timeout_s] if not self.waiting else [now + 3600.0]
        if self._cancel_deadline is not None:
            deadlines.append(self._cancel_deadline)
        return max(0.0, min(deadlines) - now)

    def _take(self, event: dict, events: list) -> None:
        kind = event.get("event")
        if kind == "exit":
            self._finish(events, "backend_crashed", _crash_message(event["returncode"], self.backend.stderr_tail()))
            return
        if event.get("id") != self.id:
            return  # an answer to another request
        self._last_event = time.monotonic()
        if kind == "done" and self.cancelling:
            self._finish(events, "cancelled", "cancelled by the user")
            return
        if kind == "started":
            self.partial = self._announced_partial(event.get("partial"))
        elif kind == "check":
            self.waiting = bool(event.get("waiting"))
        elif kind == "progress":
            self.stage = str(event.get("stage", ""))
            self.fraction = float(event.get("fraction", 0.0))
            self.message = str(event.get("message", ""))
        events.append(event)
        if kind in protocol.FINAL_EVENTS:
            self._end(event)

    def _announced_partial(self, path) -> Path | None:
        """The announced temporary folder, if it is what the protocol says: a hidden sibling of the output."""
        if not isinstance(path, str):
            return None
        partial = Path(path)
        if partial.parent != self.output.parent or not partial.name.startswith(f".{self.output.name}.partial-"):
            return None
        return partial

    def _check_deadlines(self, events: list) -> None:
        if self.finished:
            return
        now = time.monotonic()
        if self._cancel_deadline is not None and now >= self._cancel_deadline:
            self.backend.kill()
            self._finish(events, "cancelled", "cancelled by the user (the backend was stopped)")
        elif not self.waiting and now - self._last_event >= self.hang_timeout_s:
            self.backend.kill()
            message = f"the FIRE3D backend did not answer for {self.hang_timeout_s:.0f} s"
            if self.stage:
                message += f" during {self.stage}"
            message += " and was stopped"
            tail = self.backend.stderr_tail().strip()
            if tail:
                message += ". Its last output:\n" + tail
            self._finish(events, "backend_hung", message)

    def _finish(self, events: list, code: str, message: str) -> None:
        if self.cancelling and code == "backend_crashed":
            code, message = "cancelled", "cancelled by the user"
        event = {"id": self.id, "event": "error", "code": code, "message": message}
        events.append(event)
        self._end(event)

    def _end(self, event: dict) -> None:
        self.finished = True
        self.final_event = event
        if event["event"] == "error":
            # A job that did not complete leaves nothing behind: the backend cleans its temporary
            # folder when it can; when it died or was killed, the client removes the one it announced.
            if self.partial is not None and self.partial.exists():
                shutil.rmtree(self.partial, ignore_errors=True)
            if event.get("code") == "cancelled" and self.output.exists() and not self._output_existed:
                shutil.rmtree(self.output, ignore_errors=True)  # this job completed it just as the cancel arrived
