"""The real CLI (``python -m backend``, a subprocess) never writes over what it did not write (issue 14, defects 1, 3).

A command writes only into a new or empty folder, or with --overwrite into a previous output of its
own kind; never the input, a folder holding it, the current directory or the home directory. A
refusal exits 2 with a message and touches nothing; SIGTERM / SIGHUP leave no partial folder.
"""

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import swallowing_a_ctrl_c, terminal_signals

from backend.capture.types import Capture, Frame
from backend.capture.writer import write_capture
from backend.cli import main

REPO = Path(__file__).resolve().parents[1]


def capture_folder(folder: Path, frames: int = 3, size: tuple[int, int] = (32, 24)) -> Path:
    rng = np.random.default_rng(0)
    w, h = size
    K = np.array([[w, 0, w / 2 - 0.5], [0, w, h / 2 - 0.5], [0, 0, 1.0]])
    out = []
    for i in range(frames):
        T = np.eye(4)
        T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
        T[:3, 3] = [0.05 * i, -2.0, 1.0]
        depth = np.full((h, w), 2.0, np.float32)
        depth[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = 1.5
        out.append(Frame(rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth=depth, K=K, T_world_cam=T))
    return write_capture(Capture(frames=out, up=np.array([0.0, 0.0, 1.0])), folder)


def backend(*args: str, cwd: Path = REPO, env: dict | None = None) -> subprocess.CompletedProcess:
    environment = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.run([sys.executable, "-m", "backend", *args], cwd=cwd, capture_output=True, text=True,
                          env=environment, timeout=300)


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def room(tmp_path) -> Path:
    capture_folder(tmp_path / "cap")
    (tmp_path / "u").mkdir()
    (tmp_path / "u/notes.txt").write_text("hi")
    (tmp_path / "a_file.txt").write_text("keep me")
    return tmp_path


def test_capture_into_a_folder_with_user_files_exits_2_and_keeps_them(room):
    """The issue's reproduction, through the real process."""
    before = snapshot(room)
    result = backend("capture", str(room / "cap"), "-o", "u", "--no-level", cwd=room)
    assert result.returncode == 2, result.stderr
    assert "notes.txt" in result.stderr and "Traceback" not in result.stderr
    assert snapshot(room) == before and not list(room.rglob(".*partial-*"))


@pytest.mark.parametrize("target", ["cap", ".", "a_file.txt", "cap/rgb", "HOME", "dangling"])
def test_capture_refuses_an_output_that_holds_something_else(room, target, monkeypatch, capsys):
    home = room / "home"
    home.mkdir()
    (room / "dangling").symlink_to(room / "nowhere")
    monkeypatch.chdir(room)
    monkeypatch.setenv("HOME", str(home))
    before = snapshot(room)
    output = str(home) if target == "HOME" else target
    assert main(["capture", str(room / "cap"), "-o", output, "--no-level"]) == 2
    message = capsys.readouterr().err
    assert "Traceback" not in message and len(message.strip().splitlines()) == 1, message
    assert snapshot(room) == before
    assert not list(room.rglob(".*partial-*"))


def test_overwrite_replaces_only_a_previous_output_of_the_same_kind(room, capsys):
    def capture(*extra):
        return main(["capture", str(room / "cap"), "-o", str(room / "out"), "--no-level", *extra])

    assert capture() == 0
    assert capture() == 2 and "--overwrite" in capsys.readouterr().err
    assert capture("--overwrite") == 0
    (room / "out/mine.txt").write_text("mine")
    assert capture("--overwrite") == 2 and "mine.txt" in capsys.readouterr().err
    assert (room / "out/mine.txt").read_text() == "mine"
    assert main(["perceive", str(room / "cap"), "-o", str(room / "u")]) == 2
    assert (room / "u/notes.txt").read_text() == "hi"
    assert main(["perceive", str(room / "cap"), "-o", str(room / "out"), "--overwrite"]) == 2  # not a scene folder
    assert (room / "out/capture.json").is_file()


def test_output_gets_the_users_umask_permissions(room):
    result = subprocess.run(f"umask 022 && {sys.executable} -m backend capture cap -o out --no-level", shell=True,
                            cwd=room, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert result.returncode == 0, result.stderr
    assert stat.S_IMODE((room / "out").stat().st_mode) == 0o755
    assert stat.S_IMODE((room / "out/capture.json").stat().st_mode) == 0o644


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_during_reconstruct_leaves_no_partial_folder(tmp_path, signum):
    capture = capture_folder(tmp_path / "cap", frames=20, size=(64, 48))
    process = subprocess.Popen([sys.executable, "-m", "backend", "reconstruct", str(capture), "-o",
                                str(tmp_path / "scene")], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=terminal_signals)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".scene.partial-*")):  # the job has started writing
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read().decode()
        time.sleep(0.05)
    process.send_signal(signum)
    code = process.wait(120)
    assert code == 128 + signum
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]
    assert json.loads((capture / "capture.json").read_text())["frames"]


@pytest.mark.slow
def test_reconstruct_started_with_sighup_ignored_outlives_a_sighup(tmp_path):
    """``nohup python -m backend ...``: SIGHUP is ignored, so logging out must not stop the job (it exited 129)."""
    capture = capture_folder(tmp_path / "cap", frames=20, size=(64, 48))
    process = subprocess.Popen([sys.executable, "-m", "backend", "reconstruct", str(capture), "-o",
                                str(tmp_path / "scene")], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".scene.partial-*")):  # the job has started writing
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read().decode()
        time.sleep(0.05)
    process.send_signal(signal.SIGHUP)
    assert process.wait(300) == 0, process.stderr.read().decode()
    assert (tmp_path / "scene/scene.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "scene"]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_that_a_library_swallows_still_cancels_the_job_and_leaves_no_folder(tmp_path, signum):
    """trimesh catches BaseException around its imports: a Ctrl-C that landed in one was lost, and the
    job went on and wrote its scene (exit 0). The cancelled token ends it at the next check, and the
    CLI's exit status still names the signal (128 + its number)."""
    from backend.errors import Cancelled
    from backend.job import CancelToken, Job, stop_on_signals
    from backend.output import output_folder

    token = CancelToken()
    job = Job(token=token)
    with pytest.raises(Cancelled, match="no output was written") as raised:
        with stop_on_signals(token), output_folder(tmp_path / "scene", "scene") as partial:
            (partial / "scene.json").write_text("{}")
            try:  # what a library's import guard does
                os.kill(os.getpid(), signum)
                time.sleep(0.5)
            except BaseException:  # noqa: BLE001, S110
                pass
            job.check()
    assert raised.value.signum == signum
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_swallowed_while_the_capture_check_is_written_leaves_no_check_folder(room, monkeypatch, capsys):
    """``capture --check -o`` threw its token away: the swallowed Ctrl-C let it write the folder, exit 0."""
    import cv2

    monkeypatch.setattr(cv2, "imwrite", swallowing_a_ctrl_c(cv2.imwrite))
    assert main(["capture", str(room / "cap"), "--check", "-o", str(room / "check"), "--no-level"]) == 130
    assert "cancelled" in capsys.readouterr().err
    assert not (room / "check").exists() and not list(room.glob(".check.partial-*"))

