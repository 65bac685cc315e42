"""The real server process over stdin/stdout: every line gets an event or is ignored with a logged reason,
no line makes it exit, and an interrupted job leaves no partial folder (issue 14, defects 2 and 3)."""

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import terminal_signals
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.capture.types import Capture, Frame
from backend.capture.writer import write_capture

REPO = Path(__file__).resolve().parents[1]


class ServerProcess:
    """``python -m backend.server`` as Blender starts it, with a line reader that never blocks for ever."""

    def __init__(self, cwd: Path = REPO, ignored: tuple[int, ...] = ()):
        # stderr into a file, not a pipe: nobody drains a pipe while a job runs, and a server whose stderr
        # pipe is full blocks in its next log line (then it cannot even stop when signalled).
        self._stderr = tempfile.TemporaryFile()
        self.process = subprocess.Popen([sys.executable, "-m", "backend.server"], cwd=REPO, stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=self._stderr,
                                        preexec_fn=lambda: self._signals(ignored))
        self._buffer = b""

    @staticmethod
    def _signals(ignored: tuple[int, ...]) -> None:  # in the child, before exec: a terminal's, less ``ignored``
        terminal_signals()
        for signum in ignored:
            signal.signal(signum, signal.SIG_IGN)

    def stderr(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")

    def send(self, raw: bytes) -> None:
        self.process.stdin.write(raw if raw.endswith(b"\n") else raw + b"\n")
        self.process.stdin.flush()

    def event(self, timeout_s: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            assert left > 0, "the server sent nothing"
            ready, _, _ = select.select([self.process.stdout], [], [], left)
            if ready:
                chunk = os.read(self.process.stdout.fileno(), 65536)
                assert chunk, f"the server exited ({self.process.poll()}): {self.stderr()}"
                self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def events_until(self, accept, timeout_s: float = 120.0) -> list[dict]:
        seen = []
        while not seen or not accept(seen[-1]):
            seen.append(self.event(timeout_s))
        return seen

    def alive_after(self, ping_id) -> list[dict]:
        """Events up to the answer to a ping: the server must still be serving."""
        self.send(json.dumps({"id": ping_id, "op": "ping"}).encode())
        return self.events_until(lambda e: e.get("id") == ping_id and e.get("event") == "version")

    def close(self) -> int:
        if self.process.poll() is None:
            self.process.stdin.close()
            try:
                self.process.wait(60)
            except subprocess.TimeoutExpired:
                self.process.kill()
        return self.process.wait()


@pytest.fixture(scope="module")
def server():
    proc = ServerProcess()
    yield proc
    assert proc.close() == 0


BAD_LINES = {
    "not UTF-8": (b"\xff\xfe{\"id\": 1}", "not UTF-8"),
    "list id": (b'{"id": [1], "op": "cancel"}', "id must be"),
    "dict id": (b'{"id": {"a": 1}, "op": "ping"}', "id must be"),
    "bool id": (b'{"id": true, "op": "ping"}', "id must be"),
    "deep nesting": (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    "over-long line": (b'{"id": 1, "op": "ping", "pad": "' + b"x" * (2 << 20) + b'"}', "longer than"),
    "a JSON list": (b"[1, 2]", "not a JSON object"),
    "a JSON string": (b'"reconstruct"', "not a JSON object"),
    "not JSON": (b"reconstruct please", "bad message"),
    "unknown op": (b'{"id": 3, "op": "explode"}', "unknown op"),
    "op a list": (b'{"id": 3, "op": ["ping"]}', "unknown op"),
    "reconstruct without fields": (b'{"id": 4, "op": "reconstruct"}', "needs"),
    "reconstruct input a number": (b'{"id": 5, "op": "reconstruct", "input": 5, "output": "/tmp/x"}', "input"),
    "reconstruct options a list": (b'{"id": 6, "op": "reconstruct", "input": ".", "output": "/tmp/x", '
                                   b'"options": [1]}', "options"),
    "reconstruct bad option": (b'{"id": 7, "op": "reconstruct", "input": ".", "output": "/tmp/x", '
                               b'"options": {"reconstruction": {"resolution": 0}}}', "resolution"),
    "reconstruct NUL path": (b'{"id": 8, "op": "reconstruct", "input": "a\\u0000b", "output": "/tmp/x"}',
                             "does not exist"),
    "huge number": (b'{"id": 9, "op": "ping", "x": ' + b"9" * 5000 + b"}", "bad message"),
}


@pytest.mark.parametrize("case", sorted(BAD_LINES))
def test_a_bad_line_gets_an_error_event_and_the_server_keeps_serving(server, case):
    line, expected = BAD_LINES[case]
    server.send(line)
    events = server.alive_after(f"after {case}")
    errors = [e for e in events if e.get("event") == "error"]
    assert len(errors) == 1 and expected in errors[0]["message"], events
    assert errors[0]["code"] in ("protocol", "bad_input", "bad_output"), errors[0]


def test_an_empty_line_is_ignored(server):
    server.send(b"   ")
    events = server.alive_after("after empty")
    assert [e["event"] for e in events] == ["version"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=st.one_of(
    st.binary(max_size=200).filter(lambda b: b"\n" not in b),
    st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                 lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
                     st.sampled_from(["id", "op", "input", "output", "options", "overwrite", "x"]), inner,
                     max_size=5), max_leaves=10).map(lambda v: json.dumps(v).encode()),
    st.fixed_dictionaries({"id": st.integers(0, 5) | st.text(max_size=3),
                           "op": st.sampled_from(["cancel", "ping", "version", "nope", "reconstruct"]),
                           "options": st.dictionaries(st.text(max_size=8), st.integers(-5, 5), max_size=2)})
    .map(lambda v: json.dumps(v).encode()),
))
def test_any_line_is_answered_or_ignored_and_never_stops_the_server(server, line):
    server.send(line)
    events = server.alive_after("fuzz")
    assert all(e.get("event") in ("error", "version") for e in events), events
    assert all(e.get("code") != "internal" for e in events), events


def small_capture(folder: Path, frames: int = 20) -> Path:
    """A capture that reconstructs for a few seconds: long enough to interrupt."""
    rng = np.random.default_rng(0)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    out = []
    for i in range(frames):
        T = np.eye(4)
        T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looking along +Y
        T[:3, 3] = [0.05 * i, -2.0, 1.0]
        depth = np.full((48, 64), 2.0, np.float32)
        depth[16:32, 24:40] = 1.5
        out.append(Frame(rgb=rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), depth=depth, K=K, T_world_cam=T))
    return write_capture(Capture(frames=out, up=np.array([0.0, 0.0, 1.0])), folder)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGTERM", "SIGHUP", "SIGINT", "stdin closed"])
def test_an_interrupted_server_job_leaves_no_partial_folder(tmp_path, how):
    """SIGINT too: a Ctrl-C on ``blender -b`` reaches the server in Blender's process group (it exited -2
    and left ``.scene.partial-*``)."""
    capture = small_capture(tmp_path / "cap")
    proc = ServerProcess()
    try:
        proc.send(json.dumps({"id": 1, "op": "reconstruct", "input": str(capture),
                              "output": str(tmp_path / "scene")}).encode())
        started = proc.events_until(lambda e: e.get("event") in ("started", "error", "done"))[-1]
        assert started["event"] == "started", started
        assert Path(started["partial"]).is_dir()
        proc.send(b'\xff{"id": [1], "op": "cancel"}')  # a bad line mid-job: answered, the job goes on
        bad = proc.events_until(lambda e: e.get("id") is None and e.get("event") == "error")[-1]
        assert bad["code"] == "protocol" and proc.process.poll() is None
        if how == "stdin closed":
            proc.process.stdin.close()
        else:
            proc.process.send_signal(getattr(signal, how))
        code = proc.process.wait(120)
    finally:
        if proc.process.poll() is None:
            proc.process.kill()
    assert code == (0 if how == "stdin closed" else 128 + getattr(signal, how))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]  # no scene, no .scene.partial-*


def test_a_server_started_with_sighup_ignored_keeps_serving_after_one(tmp_path):
    """Under ``nohup`` SIGHUP is ignored: the server must not turn it into a stop at logout."""
    proc = ServerProcess(ignored=(signal.SIGHUP,))
    try:
        assert proc.alive_after(1)[-1]["event"] == "version"
        proc.process.send_signal(signal.SIGHUP)
        time.sleep(0.5)
        assert proc.alive_after(2)[-1]["event"] == "version"
    finally:
        assert proc.close() == 0


def test_a_server_job_refuses_an_output_holding_user_files(server, tmp_path):
    capture = small_capture(tmp_path / "cap", frames=2)
    (tmp_path / "u").mkdir()
    (tmp_path / "u/notes.txt").write_text("hi")
    for output in (tmp_path / "u", tmp_path, capture, tmp_path / "u/notes.txt"):
        server.send(json.dumps({"id": "o", "op": "reconstruct", "input": str(capture), "output": str(output)})
                    .encode())
        error = server.events_until(lambda e: e.get("id") == "o")[-1]
        assert error["event"] == "error" and error["code"] == "bad_output", error
    assert (tmp_path / "u/notes.txt").read_text() == "hi"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "u"]
