"""Every bad capture is refused with a message naming the file and the fix, and nothing is written."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.capture import CaptureConfig, read_capture
from backend.capture.types import Capture, Frame
from backend.capture.validate import suggest_depth_scale
from backend.capture.writer import write_capture
from backend.cli import main
from backend.errors import Fire3DError

W, H = 32, 24
K = np.array([[30.0, 0.0, 15.5], [0.0, 28.0, 11.5], [0.0, 0.0, 1.0]])


def good_capture(tmp_path: Path, n: int = 3, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.0, 1.5]
        frames.append(Frame(rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                            depth=rng.uniform(0.5, 4.0, (H, W)).astype(np.float32), K=K, T_world_cam=T))
    return write_capture(Capture(frames=frames, up=np.array([0.0, 0.0, 1.0])), tmp_path / "capture")


def edit_json(folder: Path, change) -> None:
    meta = json.loads((folder / "capture.json").read_text())
    change(meta)
    (folder / "capture.json").write_text(json.dumps(meta))


def refuse(capsys, folder: Path, *expected: str, extra: tuple[str, ...] = ()) -> str:
    """Run the CLI: it must exit non-zero, say each ``expected`` phrase and write no output folder."""
    out = folder.parent / "out"
    try:
        code = main(["capture", str(folder), "-o", str(out), "--no-level", *extra])
    except SystemExit as exc:  # argparse refuses a bad flag value before the command runs
        code = exc.code
    assert code == 2
    message = capsys.readouterr().err
    for phrase in expected:
        assert phrase in message, message
    assert not out.exists()
    assert not list(folder.parent.glob(".out.partial-*"))
    return message


def test_good_capture_passes(tmp_path, capsys):
    folder = good_capture(tmp_path)
    assert main(["capture", str(folder), "-o", str(tmp_path / "out"), "--no-level"]) == 0
    assert (tmp_path / "out" / "capture.json").is_file()


def test_missing_frame(tmp_path, capsys):
    folder = good_capture(tmp_path)
    (folder / "depth" / "000001.png").unlink()
    refuse(capsys, folder, "depth/000001.png is missing")


def test_unreadable_frame(tmp_path, capsys):
    folder = good_capture(tmp_path)
    (folder / "rgb" / "000002.png").write_bytes(b"not an image at all")
    refuse(capsys, folder, "rgb/000002.png cannot be read", "re-export")


def test_rgb_depth_size_mismatch(tmp_path, capsys):
    folder = good_capture(tmp_path)
    cv2.imwrite(str(folder / "depth" / "000000.png"), np.full((H // 2, W // 2), 1000, np.uint16))
    refuse(capsys, folder, "depth/000000.png is 16x12", "rgb/000000.png is 32x24", "same size")


def test_intrinsics_missing(tmp_path, capsys):
    folder = good_capture(tmp_path)
    edit_json(folder, lambda m: m["frames"][1].pop("K"))
    refuse(capsys, folder, "rgb/000001.png", "intrinsics are missing")


@pytest.mark.parametrize("pose, phrase", [
    (np.diag([2.0, 2.0, 2.0, 1.0]), "not rigid"),                 # scaled
    (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),               # det = -1
    (np.array([[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]), "not rigid"),  # sheared
])
def test_non_rigid_pose(tmp_path, capsys, pose, phrase):
    folder = good_capture(tmp_path)
    edit_json(folder, lambda m: m["frames"][2].update(T_world_cam=pose.tolist()))
    refuse(capsys, folder, "rgb/000002.png", phrase)


def test_non_finite_pose(tmp_path, capsys):
    folder = good_capture(tmp_path)
    text = (folder / "capture.json").read_text()
    meta = json.loads(text)
    meta["frames"][0]["T_world_cam"][0][3] = float("nan")
    (folder / "capture.json").write_text(json.dumps(meta))  # json writes NaN, Python reads it back
    refuse(capsys, folder, "rgb/000000.png", "NaN or infinite")


@pytest.mark.parametrize("given, suggested", [("1", "1000"), ("1000000", "1000")])
def test_implausible_depth_scale_suggests_the_right_one(tmp_path, capsys, given, suggested):
    folder = good_capture(tmp_path)
    refuse(capsys, folder, "implausible for a room", f"--depth-scale {suggested}", extra=("--depth-scale", given))


def test_suggested_depth_scale():
    assert suggest_depth_scale(1000.0, 25.0) == 10000  # stored in 0.1 mm, read as mm: 10x too deep
    assert suggest_depth_scale(1.0, 2500.0) == 1000
    assert suggest_depth_scale(6553.5, 0.0025) == 10


def test_all_invalid_depth_frame_is_named(tmp_path, capsys):
    folder = good_capture(tmp_path)
    cv2.imwrite(str(folder / "depth" / "000001.png"), np.zeros((H, W), np.uint16))
    refuse(capsys, folder, "rgb/000001.png", "no valid pixels")
    refuse(capsys, good_capture(tmp_path / "b"), "no valid pixels", extra=("--depth-max", "0.1"))


def test_too_few_frames(tmp_path):
    folder = good_capture(tmp_path, n=2)
    with pytest.raises(Fire3DError, match="2 frame\\(s\\).*at least 3"):
        read_capture(folder, CaptureConfig(min_frames=3, level=False))


def test_empty_and_unknown_inputs(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    refuse(capsys, tmp_path / "empty", "no supported capture format")
    refuse(capsys, tmp_path / "nothing_here", "does not exist")
    folder = good_capture(tmp_path)
    refuse(capsys, folder, "cannot be 'colmap'", "'nerfstudio'", extra=("--format", "colmap"))
    edit_json(folder, lambda m: m.update(frames=[]))
    refuse(capsys, folder, "holds no frames")


def test_too_few_photos_are_refused_plainly(tmp_path, capsys):
    for i in range(3):
        rgb = np.random.default_rng(i).integers(0, 256, (H, W, 3), dtype=np.uint8)
        cv2.imwrite(str(tmp_path / f"photo_{i}.jpg"), rgb)
    (tmp_path / "photos").mkdir()
    for p in tmp_path.glob("*.jpg"):
        p.rename(tmp_path / "photos" / p.name)
    refuse(capsys, tmp_path / "photos", "only 3 usable keyframes", "walk sideways")


# ---- fuzzing: damaged files give a Fire3DError (never another exception) and no output ----------------------


PRINTABLE = b"0123456789.-+eE ,[]{}\":naNinf\n\tabcxyz"


def flip_bytes(path: Path, rng: np.random.Generator, count: int, printable: bool = False) -> None:
    """Damage ``count`` random bytes: XOR noise, or (``printable``) characters that keep the text
    decodable so the damage reaches number and structure parsing."""
    data = bytearray(path.read_bytes())
    for pos in rng.integers(0, len(data), count):
        data[pos] = PRINTABLE[int(rng.integers(len(PRINTABLE)))] if printable else data[pos] ^ int(rng.integers(1, 256))
    path.write_bytes(bytes(data))


def run_damaged(folder: Path) -> int:
    """The CLI's exit code on a damaged capture; any exception other than Fire3DError fails the test."""
    out = folder.parent / "out"
    code = main(["capture", str(folder), "-o", str(out), "--no-level"])
    assert code in (0, 2)
    if code == 2:
        assert not out.exists()
    return code


def write_log_capture(root: Path) -> Path:
    rng = np.random.default_rng(1)
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(3):
        cv2.imwrite(str(root / "color" / f"{i:05d}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), rng.integers(500, 3000, (H, W)).astype(np.uint16))
    (root / "intrinsic.json").write_text(json.dumps({"width": W, "height": H,
                                                     "intrinsic_matrix": K.T.ravel().tolist()}))
    poses = "".join(f"{i} {i} {i + 1}\n" + "\n".join(" ".join(f"{v:.8f}" for v in r) for r in np.eye(4)) + "\n"
                    for i in range(3))
    (root / "trajectory.log").write_text(poses)
    return root


def test_fuzz_capture_json(tmp_path, capsys):
    folder = good_capture(tmp_path)
    original = (folder / "capture.json").read_bytes()
    codes = []
    for seed in range(40):
        (folder / "capture.json").write_bytes(original)
        flip_bytes(folder / "capture.json", np.random.default_rng(seed), 1 + seed % 4, printable=seed % 4 != 0)
        codes.append(run_damaged(folder))
        shutil.rmtree(folder.parent / "out", ignore_errors=True)
    assert codes.count(2) >= 20  # most damage is caught; the rest still reads a valid capture


@pytest.mark.parametrize("seed", range(4))
def test_fuzz_images(tmp_path, capsys, seed):
    folder = good_capture(tmp_path)
    rng = np.random.default_rng(seed)
    flip_bytes(folder / "rgb" / "000001.png", rng, 8)
    flip_bytes(folder / "depth" / "000002.png", rng, 8)
    assert run_damaged(folder) == 2  # PNG checksums catch any flipped byte


@pytest.mark.parametrize("target", ["rgb/000000.png", "depth/000001.png", "capture.json"])
def test_truncated_files(tmp_path, capsys, target):
    folder = good_capture(tmp_path)
    data = (folder / target).read_bytes()
    (folder / target).write_bytes(data[: len(data) // 2])
    assert run_damaged(folder) == 2


@pytest.mark.parametrize("seed", range(6))
def test_fuzz_log_trajectory(tmp_path, capsys, seed):
    root = write_log_capture(tmp_path / "log")
    rng = np.random.default_rng(seed)
    lines = (root / "trajectory.log").read_text().splitlines()
    damage = seed % 3
    if damage == 0:
        lines = lines[: int(rng.integers(1, len(lines)))]  # truncated
    elif damage == 1:
        k = int(rng.integers(0, len(lines)))
        lines[k] = lines[k].replace(lines[k].split()[0], "nan", 1)  # a NaN (or a non-integer header)
    (root / "trajectory.log").write_text("\n".join(lines) + "\n")
    if damage == 2:
        flip_bytes(root / "trajectory.log", rng, 6)
    code = run_damaged(root)
    if damage in (0, 1):
        assert code == 2


@pytest.mark.parametrize("damage", ["nan", "short_row", "flip"])
def test_fuzz_text_poses_and_intrinsics(tmp_path, capsys, damage):
    root = write_log_capture(tmp_path / "log")
    path = root / "intrinsic.json"
    if damage == "nan":
        path.write_text(json.dumps({"intrinsic_matrix": [float("nan")] * 9}))
    elif damage == "short_row":
        path.write_text(json.dumps({"intrinsic_matrix": [1, 2, 3]}))
    else:
        flip_bytes(path, np.random.default_rng(3), 5)
    code = run_damaged(root)
    if damage != "flip":
        assert code == 2
