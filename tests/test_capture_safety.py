"""Capture gaps of issue 14, each with its regression test, and property tests over the capture readers.

Every case runs the real ``capture`` command (backend.cli.main) on files on disk: it either writes a
complete capture folder or exits 2 with a message naming the file, leaving no output folder, no
partial folder, and nothing written outside the output folder.
"""

import json
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend import settings as config_settings
from backend.capture.types import Capture, Frame
from backend.capture.writer import write_capture
from backend.cli import main
from backend.config import ReconstructConfig, load_config
from backend.errors import Fire3DError

W, H = 32, 24
K = np.array([[30.0, 0.0, 15.5], [0.0, 28.0, 11.5], [0.0, 0.0, 1.0]])
FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def good_capture(folder: Path, n: int = 3, with_gt: bool = False) -> Path:
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.0, 1.5]
        frames.append(Frame(rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                            depth=rng.uniform(0.5, 4.0, (H, W)).astype(np.float32), K=K, T_world_cam=T))
    folder = write_capture(Capture(frames=frames, up=np.array([0.0, 0.0, 1.0])), folder)
    if with_gt:
        (folder / "gt/meshes").mkdir(parents=True)
        (folder / "gt/scene_gt.json").write_text(json.dumps({"format": "fire3d-gt", "version": 1, "objects": []}))
    return folder


def edit_json(folder: Path, change) -> None:
    meta = json.loads((folder / "capture.json").read_text())
    change(meta)
    (folder / "capture.json").write_text(json.dumps(meta))


def files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def run_capture(capsys, folder: Path, *extra: str) -> tuple[int, str]:
    """The real command; asserts that a refusal leaves no output and no partial folder behind."""
    out = folder.parent / "out"
    try:
        code = main(["capture", str(folder), "-o", str(out), "--no-level", *extra])
    except SystemExit as exc:
        code = exc.code
    message = capsys.readouterr().err
    assert not list(folder.parent.glob(".out.partial-*"))
    assert code in (0, 2), message
    if code == 2:
        assert not out.exists() and "Traceback" not in message
    else:
        assert (out / "capture.json").is_file()
    return code, message


def refuse(capsys, folder: Path, *phrases: str, extra: tuple[str, ...] = ()) -> str:
    code, message = run_capture(capsys, folder, *extra)
    assert code == 2, message
    for phrase in phrases:
        assert phrase in message, message
    return message


def test_a_truncated_jpeg_frame_is_refused(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap")
    rgb = cv2.imread(str(folder / "rgb/000001.png"))
    ok, jpeg = cv2.imencode(".jpg", rgb)
    (folder / "rgb/000001.jpg").write_bytes(jpeg.tobytes()[: len(jpeg) * 2 // 3])
    edit_json(folder, lambda m: m["frames"][1].update(rgb="rgb/000001.jpg"))
    refuse(capsys, folder, "rgb/000001.jpg is truncated")


def test_a_truncated_png_frame_is_refused(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap")
    data = (folder / "depth/000002.png").read_bytes()
    (folder / "depth/000002.png").write_bytes(data[:-12])  # only the end chunk is missing
    refuse(capsys, folder, "depth/000002.png is truncated")


def test_frames_of_different_sizes_are_refused_unless_resized_on_purpose(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap")
    for stream in ("rgb", "depth"):
        path = folder / stream / "000001.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), cv2.resize(img, (W * 2, H * 2), interpolation=cv2.INTER_NEAREST))
    edit_json(folder, lambda m: m["frames"][1].update(width=W * 2, height=H * 2))
    refuse(capsys, folder, "000001.png is 64x48", "--resize WxH")
    code, _ = run_capture(capsys, folder, "--resize", f"{W}x{H}")
    assert code == 0
    meta = json.loads((tmp_path / "out/capture.json").read_text())
    assert {(f["width"], f["height"]) for f in meta["frames"]} == {(W, H)}


def test_a_declared_200000_square_image_is_refused_before_decoding(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap")

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", 200_000, 200_000, 8, 2, 0, 0, 0)
    (folder / "rgb/000000.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
                                            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))
    refuse(capsys, folder, "000000.png declares a 200000x200000 image")


def test_a_capture_json_nested_200k_deep_is_refused(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap")
    (folder / "capture.json").write_text("[" * 200_000 + "]" * 200_000)
    refuse(capsys, folder, "nested more than")


@pytest.mark.parametrize("path", ["../outside.png", "/etc/hostname", "link"])
def test_frame_files_outside_the_capture_are_refused(tmp_path, capsys, path):
    folder = good_capture(tmp_path / "cap")
    cv2.imwrite(str(tmp_path / "outside.png"), np.zeros((H, W, 3), np.uint8))
    if path == "link":
        (folder / "rgb/000000.png").unlink()
        (folder / "rgb/000000.png").symlink_to(tmp_path / "outside.png")
    else:
        edit_json(folder, lambda m: m["frames"][0].update(rgb=path))
    refuse(capsys, folder, "outside the capture")


def test_gt_symlinks_out_of_the_capture_are_refused_not_copied(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap", with_gt=True)
    (tmp_path / "secret.ply").write_text("not yours")
    (folder / "gt/meshes/chair_0.ply").symlink_to(tmp_path / "secret.ply")
    refuse(capsys, folder, "chair_0.ply is a symbolic link", "outside the capture")


def test_a_gt_symlink_loop_is_refused_cleanly(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap", with_gt=True)
    os.symlink("b.ply", folder / "gt/meshes/a.ply")
    os.symlink("a.ply", folder / "gt/meshes/b.ply")
    refuse(capsys, folder, "link loop")
    os.unlink(folder / "gt/meshes/a.ply")
    os.unlink(folder / "gt/meshes/b.ply")
    os.symlink("..", folder / "gt/meshes/up")  # a folder link that would recurse for ever
    refuse(capsys, folder, "symbolic link to a folder")


def test_a_gt_symlink_inside_the_capture_is_copied_as_a_file(tmp_path, capsys):
    folder = good_capture(tmp_path / "cap", with_gt=True)
    (folder / "gt/meshes/real.ply").write_text("ply")
    (folder / "gt/meshes/alias.ply").symlink_to("real.ply")
    code, _ = run_capture(capsys, folder)
    copied = tmp_path / "out/gt/meshes/alias.ply"
    assert code == 0 and copied.is_file() and not copied.is_symlink() and copied.read_text() == "ply"


@pytest.mark.parametrize("flag", ["--resize=0", "--resize=0x0", "--max-frames=-1", "--stride=0",
                                  "--depth-scale=0", "--depth-max=-1"])
def test_capture_options_out_of_range_exit_2(tmp_path, capsys, flag):
    refuse(capsys, good_capture(tmp_path / "cap"), "must be", extra=(flag,))


@pytest.mark.parametrize("flag", ["--resolution=0", "--max-faces=0", "--meshing.texture-size=0"])
def test_reconstruct_options_out_of_range_exit_2_before_anything_runs(tmp_path, capsys, flag):
    folder = good_capture(tmp_path / "cap")
    try:
        code = main(["reconstruct", str(folder), "-o", str(tmp_path / "scene"), flag])
    except SystemExit as exc:
        code = exc.code
    assert code == 2 and not (tmp_path / "scene").exists()
    assert "Traceback" not in capsys.readouterr().err


def _numeric_settings() -> list[tuple[str, dict]]:
    return [(path, entry) for path, entry in config_settings.schema(ReconstructConfig).items()
            if any(t in str(entry["type"]) for t in ("int", "float"))]


def test_every_numeric_setting_has_a_range():
    unbounded = [path for path, entry in _numeric_settings() if entry.get("min") is None and entry.get("max") is None]
    assert not unbounded


@settings(max_examples=60, deadline=None)
@given(choice=st.integers(0, len(_numeric_settings()) - 1), beyond=st.floats(1e-3, 1e30), below=st.booleans())
def test_numbers_outside_a_settings_range_are_a_fire3d_error(choice, beyond, below):
    path, entry = _numeric_settings()[choice]
    bound = entry.get("min") if below else entry.get("max")
    if bound is None:
        return
    value = bound - beyond if below else bound + beyond
    if "float" not in str(entry["type"]):
        value = int(np.floor(value) if below else np.ceil(value))
        if value == bound:
            value += -1 if below else 1
    section, name = path.split(".", 1) if "." in path else (None, path)
    overrides = {section: {name: value}} if section else {name: value}
    with pytest.raises(Fire3DError, match=name):
        load_config(overrides)


# --- property tests ---------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2 ** 70), 2 ** 70) | st.floats(allow_nan=True) | st.text(max_size=10)
    | st.sampled_from(["../x.png", "/etc/passwd", "rgb/000000.png", "gt", "\0"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def _paths(value, prefix=()):
    yield prefix
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield from _paths(child, (*prefix, key))


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    return good_capture(tmp_path_factory.mktemp("template") / "cap")


def _fresh(template: Path, tmp_path: Path, name: str) -> Path:
    import shutil

    target = tmp_path / name
    shutil.rmtree(target, ignore_errors=True)
    shutil.rmtree(tmp_path / "out", ignore_errors=True)
    shutil.copytree(template, target)
    return target


@FAST
@given(data=st.data())
def test_capture_json_with_a_value_replaced_works_or_exits_2(template, tmp_path, capsys, data):
    folder = _fresh(template, tmp_path, "cap")
    meta = json.loads((folder / "capture.json").read_text())
    where = data.draw(st.sampled_from(list(_paths(meta))[1:]))
    target = meta
    for key in where[:-1]:
        target = target[key]
    target[where[-1]] = data.draw(JSON_VALUES)
    (folder / "capture.json").write_text(json.dumps(meta, allow_nan=True))
    before = files_under(tmp_path)
    run_capture(capsys, folder)
    assert {p for p in files_under(tmp_path) - before if not p.startswith("out")} == set()


@FAST
@given(name=st.sampled_from(["rgb/000000.png", "depth/000001.png", "capture.json"]), cut=st.floats(0, 1),
       flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=4))
def test_truncated_or_flipped_capture_files_work_or_exit_2(template, tmp_path, capsys, name, cut, flips):
    folder = _fresh(template, tmp_path, "cap")
    data = bytearray((folder / name).read_bytes())
    if cut < 0.5:
        data = data[: int(len(data) * cut * 2)]
    for where, mask in flips:
        if data:
            data[min(int(where * len(data)), len(data) - 1)] ^= mask
    (folder / name).write_bytes(bytes(data))
    run_capture(capsys, folder)


@pytest.fixture(scope="module")
def log_template(tmp_path_factory) -> Path:
    from test_capture_validation import write_log_capture

    return write_log_capture(tmp_path_factory.mktemp("log_template") / "log")


TEXT_FILES = {"trajectory.log": "0123456789 .-+einaf#,\n", "intrinsic.json": '0123456789 .-e[]{}":,\nwidthhegK'}


@FAST
@given(name=st.sampled_from(sorted(TEXT_FILES)), data=st.data())
def test_any_text_in_an_open3d_log_capture_works_or_exits_2(log_template, tmp_path, capsys, name, data):
    """The text formats: random trajectories and intrinsics (NaN, huge numbers, short rows, brackets)."""
    folder = _fresh(log_template, tmp_path, "log")
    original = (folder / name).read_text()
    text = data.draw(st.one_of(st.text(TEXT_FILES[name], max_size=300),
                               st.integers(0, len(original)).map(lambda cut: original[:cut])))
    (folder / name).write_text(text)
    run_capture(capsys, folder)
