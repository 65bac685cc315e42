"""What a running job's stages report to and check: progress, streamed objects, one cancellation token.

The outermost entry (a CLI command, a server job, a benchmark) makes one :class:`Job` and passes
it down; every stage calls :meth:`Job.report` between units of work, which raises
:class:`backend.errors.Cancelled` once the token is set (from another thread, a signal handler or
the server's ``cancel`` op). Stages never catch it: the entry's output folder
(:mod:`backend.output`) removes what the job wrote.
"""

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from backend.errors import Cancelled

Progress = Callable[[str, float, str], None]
"""``progress(stage, overall_fraction, message)``."""

STAGE_SHARE = {"capture": (0.0, 0.1), "perception": (0.1, 0.25), "reconstruction": (0.25, 0.5),
               "meshing": (0.5, 0.6), "uv": (0.6, 0.65), "baking": (0.65, 0.9), "export": (0.9, 1.0)}
"""Where each stage's own 0–1 progress falls in the job's overall fraction."""


def job_cores() -> int:
    """How many cores a job's thread pools and child processes use: ``OMP_NUM_THREADS``, which a batch
    worker sets to its share of the machine (the native kernels and torch read it too), else the cores
    this process may run on. Read from the environment, not from the OpenMP runtime, whose count is per
    thread and changes while torch holds it at one thread."""
    import os

    try:
        return max(1, int(os.environ.get("OMP_NUM_THREADS", "")))
    except ValueError:
        pass
    if hasattr(os, "sched_getaffinity"):  # Linux: honours taskset and container CPU sets
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


class CancelToken:
    """Set once, from any thread; checked by the job between units of work."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = "cancelled by the user"
        self.signum: int | None = None
        """The signal that cancelled it, if one did (the CLI exits 128 + it)."""

    def cancel(self, reason: str = "cancelled by the user", signum: int | None = None) -> None:
        if not self._event.is_set():
            self.reason, self.signum = reason, signum
        self._event.set()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def check(self) -> None:
        if self._event.is_set():
            raise Cancelled(self.reason, self.signum)


class Job:
    """One job's progress callback, object stream and cancellation token."""

    def __init__(self, progress: Progress | None = None, token: CancelToken | None = None,
                 on_object: Callable[[dict, dict], None] | None = None,
                 on_check: Callable[[dict, str, bool], None] | None = None,
                 confirm: Callable[[], None] | None = None):
        self.progress = progress
        self.token = token or CancelToken()
        self._on_object = on_object
        self._on_check = on_check
        self._confirm = confirm
        """Blocks until the client says go on (returns) or cancel (raises Cancelled); None: nobody to ask."""

    def check(self) -> None:
        """Raise Cancelled when the job has been cancelled."""
        self.token.check()

    def report(self, stage: str, fraction: float, message: str = "") -> None:
        """Stage ``stage`` is ``fraction`` (0–1) done; raises Cancelled when the job was cancelled."""
        self.token.check()
        if self.progress is not None:
            lo, hi = STAGE_SHARE.get(stage, (0.0, 1.0))
            self.progress(stage, lo + (hi - lo) * min(max(fraction, 0.0), 1.0), message)

    def capture_checked(self, report: dict, picture: Path, ask: bool) -> None:
        """The capture check's report (``capture_check.json``). With ``ask``, a capture with a problem
        waits here for the client's decision before the long stages run."""
        waiting = ask and not report.get("ok", True) and self._confirm is not None
        if self._on_check is not None:
            self._on_check(report, str(picture), waiting)
        if waiting:
            self._confirm()
        self.token.check()

    def object_written(self, entry: dict, folder: Path) -> None:
        """A scene.json entry whose files are now complete under ``folder`` (absolute paths sent along)."""
        if self._on_object is None:
            return
        files = {"mesh": str(Path(folder, entry["mesh"]).absolute())}
        if entry.get("physics", {}).get("collision_parts"):
            files["collision_parts"] = [str(Path(folder, p).absolute()) for p in entry["physics"]["collision_parts"]]
        self._on_object(entry, files)


STOP_SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None)


def not_ignored(signals) -> list[int]:
    """Those of ``signals`` whose handler is not SIG_IGN: whoever started this process ignored the
    others on purpose (``nohup`` ignores SIGHUP, so the job must outlive the terminal)."""
    return [s for s in signals if signal.getsignal(s) is not signal.SIG_IGN]


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived: unwinds like Ctrl-C (no ``except Exception`` swallows it)."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}; no output was written")
        self.signum = signum


def stopped_by(exc: BaseException) -> Stopped | None:
    """The :class:`Stopped` behind ``exc``: a signal that arrived inside an extension module (while it was
    being imported, say) comes back wrapped in that module's own error."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, Stopped):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


@contextmanager
def stop_on_signals(token: CancelToken) -> Iterator[None]:
    """While the block runs, SIGTERM and SIGHUP cancel ``token`` and interrupt the main thread with
    :class:`Stopped`, so the entry's output folder is cleaned up as on Ctrl-C (a signal that was ignored
    when the block began stays ignored, as under ``nohup``); Ctrl-C (SIGINT) also
    cancels ``token`` before it raises KeyboardInterrupt. The token is what makes a signal stick: a
    library may swallow the exception (trimesh catches BaseException around its imports, so a
    Ctrl-C during one was lost and the job wrote its scene), and the job's next check raises
    Cancelled instead. The previous handlers come back afterwards. Only the main thread may install
    handlers; elsewhere this only yields.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        token.cancel(f"stopped by {signal.Signals(signum).name}; no output was written", signum)
        raise Stopped(signum)

    def interrupt(signum, frame):
        token.cancel("interrupted; no output was written", signum)
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in not_ignored(STOP_SIGNALS)}
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # one that ignores Ctrl-C keeps doing so
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
