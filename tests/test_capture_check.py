"""The capture check tells a good recording from a bad one (blurred, depth missing, camera turning on the
spot, most of the floor never seen) in plain words, and writes its report and picture from the CLI."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from raycast_room import RaycastRoom, circle_poses, intrinsics, room_boxes

from backend.capture.check import check_capture
from backend.capture.types import Capture
from backend.capture.writer import write_capture
from backend.geometry import look_at

W, H = 160, 120


def room_capture(poses) -> Capture:
    room = RaycastRoom(room_boxes())
    K = intrinsics(W, H)
    rng = np.random.default_rng(0)
    frames = [room.render(T, K, W, H) for T in poses]
    for i, f in enumerate(frames):
        f.name = f"frame_{i}"
        # Real rooms have texture; the renderer's flat colours would read as blurred.
        f.rgb = np.clip(f.rgb + rng.normal(0, 25, f.rgb.shape[:2])[..., None], 0, 255).astype(np.uint8)
    return Capture(frames=frames, up=np.array([0.0, 0.0, 1.0]), source="room")


@pytest.fixture(scope="module")
def good() -> Capture:
    return room_capture(circle_poses(24))


@pytest.fixture(scope="module")
def bad() -> Capture:
    """Standing in a corner, turning 90 degrees, looking at the walls; every other frame blurred, every
    third frame's depth lost on its left 60% (a window, say)."""
    eye = np.array([1.2, -1.8, 1.4])
    poses = [look_at(eye, eye + [np.cos(a), np.sin(a), -0.25]) for a in np.radians(np.linspace(90, 180, 16))]
    capture = room_capture(poses)
    for i in range(0, 16, 2):
        capture.frames[i].rgb = cv2.GaussianBlur(capture.frames[i].rgb, (0, 0), 3)
    for i in range(1, 16, 3):
        capture.frames[i].depth[:, : int(0.6 * W)] = 0
    return capture


def test_good_capture_has_nothing_to_fix(good):
    check = check_capture(good)
    assert check.ok and not check.findings, [f.sentence() for f in check.findings]
    assert check.floor_seen_share > 0.8
    assert check.parallax > 1.0  # walked a circle of 2.6 m across


def test_bad_capture_findings_say_what_to_do(bad):
    check = check_capture(bad)
    by_code = {f.code: f for f in check.findings}
    assert {"blurred", "sparse_depth", "pure_rotation", "floor_unseen"} <= set(by_code)
    assert by_code["blurred"].frames == list(range(0, 16, 2))
    assert by_code["sparse_depth"].frames == list(range(1, 16, 3))
    assert "move sideways while filming" in by_code["pure_rotation"].advice.lower()
    assert "was never seen" in by_code["floor_unseen"].message
    assert check.floor_seen_share < 0.7 and not check.ok
    assert {q.grade for q in check.frames} == {"good", "fair", "poor"}


def test_rgb_only_frames_without_texture_are_reported(good):
    blank = Capture(frames=[type(f)(rgb=np.full_like(f.rgb, 128), name=f.name) for f in good.frames[:4]])
    check = check_capture(blank)
    assert check.rgb_only
    assert [f.code for f in check.findings] == ["blurred", "few_features", "rgb_only"]


def test_cli_check_writes_report_and_picture(tmp_path, bad, repo_root):
    write_capture(bad, tmp_path / "bad")
    out = tmp_path / "report"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(tmp_path / "bad"), "--check", "-o",
                             str(out), "--no-level"], cwd=repo_root, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "move sideways while filming" in result.stdout.lower()
    report = json.loads((out / "capture_check.json").read_text())
    assert report["format"] == "fire3d-capture-check" and report["ok"] is False
    assert len(report["frames"]) == 16 and report["frames"][0]["grade"] == "poor"
    picture = cv2.imread(str(out / "capture_check.png"))
    assert picture is not None and picture.shape[0] > 300
    again = subprocess.run([sys.executable, "-m", "backend", "capture", str(tmp_path / "bad"), "--check", "-o",
                            str(out)], cwd=repo_root, capture_output=True, text=True)
    assert again.returncode == 2 and "--overwrite" in again.stderr  # never replaces a report silently


class ServerProcess:
    """The real backend server over its real stdin/stdout (its lines read on a thread, so waits can time out)."""

    def __init__(self, repo_root):
        import queue
        import threading

        self.process = subprocess.Popen([sys.executable, "-m", "backend.server"], cwd=repo_root, stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [self.lines.put(line) for line in self.process.stdout], daemon=True).start()

    def send(self, message: dict) -> None:
        self.process.stdin.write(json.dumps(message) + "\n")
        self.process.stdin.flush()

    def until(self, *events: str, timeout_s: float = 240.0) -> list[dict]:
        """Events up to the first of ``events``; an error that was not asked for fails the test at once."""
        import queue
        import time

        seen, deadline = [], time.monotonic() + timeout_s
        while True:
            try:
                seen.append(json.loads(self.lines.get(timeout=max(0.1, deadline - time.monotonic()))))
            except queue.Empty:
                raise AssertionError(f"no {events} within {timeout_s:.0f} s: {seen}") from None
            if seen[-1]["event"] in events:
                return seen
            assert seen[-1]["event"] != "error", seen

    def close(self) -> None:
        self.process.stdin.close()
        try:
            assert self.process.wait(timeout=60) == 0
        finally:
            self.process.kill()



def test_a_job_that_asks_waits_after_a_failed_check_until_told(tmp_path, bad, repo_root):
    """options capture.check = ask: the job stops after the capture stage with the findings, and goes no
    further until the client says go on (then scene.json records the verdict) or cancel (then nothing is left)."""
    write_capture(bad, tmp_path / "bad")
    server = ServerProcess(repo_root)
    try:
        options = {"capture": {"check": "ask", "level": False}, "texture_size": 512}
        server.send({"id": 1, "op": "reconstruct", "input": str(tmp_path / "bad"), "output": str(tmp_path / "a"),
                     "options": options})
        events = server.until("check")
        check = events[-1]
        assert check["waiting"] is True and check["report"]["ok"] is False
        assert "pure_rotation" in {f["code"] for f in check["report"]["findings"]}
        assert not [e for e in events if e["event"] == "progress" and e["stage"] != "capture"]
        server.send({"id": 1, "op": "cancel"})
        assert server.until("error")[-1]["code"] == "cancelled"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["bad"]  # no scene, no temporary folder

        server.send({"id": 2, "op": "reconstruct", "input": str(tmp_path / "bad"), "output": str(tmp_path / "b"),
                     "options": options})
        assert server.until("check")[-1]["waiting"] is True
        server.send({"id": 2, "op": "continue"})
        done = server.until("done", "error")[-1]
        assert done["event"] == "done", done
        scene = json.loads((tmp_path / "b" / "scene.json").read_text())
        assert scene["capture_check"]["ok"] is False
        assert any("move sideways while filming" in s.lower() for s in scene["capture_check"]["findings"])
        assert (tmp_path / "b" / "capture_check.json").is_file() and (tmp_path / "b" / "capture_check.png").is_file()
    finally:
        server.close()
