"""Many clips at once: ``python -m backend batch`` in local worker processes and as Ray tasks.

Real clips (small generated rooms), the real pipeline in real worker processes, the real Ray
(a local ``ray.init`` on this machine). A clip that fails must not stop the others, a rerun must
skip what is finished and redo what a killed run left half-written, and Ray's scene folders must
be the local workers' byte for byte (apart from the timings in scene.json).
"""

import json
import sys
from pathlib import Path

import pytest
from conftest import swallowing_a_ctrl_c

from backend.batch import SUMMARY_NAME, Clip, clips_from, run_batch, scene_files
from backend.cli import main
from backend.config import load_config
from backend.errors import Fire3DError
from backend.settings import to_dict

SMALL = ["--gt-perception", "--texture-size", "512", "--max-faces", "2000", "--usd", "usdc"]


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> list[Path]:
    from backend.eval.synth import generate_scene

    root = tmp_path_factory.mktemp("clips")
    return [generate_scene("sparse", seed, root / f"room_{seed}", width=160, height=120, n_frames=12, n_objects=2)
            for seed in (0, 1)]


@pytest.fixture(scope="module")
def local_batch(clips, tmp_path_factory):
    """A batch in 2 worker processes over two good clips and a bad one, after a killed run left a partial folder."""
    out = tmp_path_factory.mktemp("batch") / "out"
    out.mkdir()
    stale = out / ".room_1.partial-k1lled"
    (stale / "objects").mkdir(parents=True)
    (stale / "objects" / "obj_000.glb").write_bytes(b"half")
    bad = clips[0].parent / "not_a_capture"
    bad.mkdir(exist_ok=True)
    (bad / "notes.txt").write_text("no frames here")
    code = main(["batch", str(clips[0]), str(bad), str(clips[1]), "-o", str(out), "--workers", "2", *SMALL])
    return out, code, bad


def test_batch_reconstructs_every_good_clip_and_reports_the_bad_one(local_batch, clips, capsys):
    Usd = pytest.importorskip("pxr.Usd")
    out, code, bad = local_batch
    assert code == 2  # one clip failed: a problem the user can fix
    summary = json.loads((out / SUMMARY_NAME).read_text())
    rows = {row["clip"]: row for row in summary["clips"]}
    assert [row["clip"] for row in summary["clips"]] == ["room_0", "not_a_capture", "room_1"]
    assert rows["not_a_capture"]["status"] == "failed" and str(bad) in rows["not_a_capture"]["message"]
    for clip in clips:
        row = rows[clip.name]
        assert row["status"] == "done" and row["seconds"] > 0
        scene = json.loads((out / clip.name / "scene.json").read_text())
        gt = json.loads((clip / "gt" / "scene_gt.json").read_text())
        assert row["objects"] == sum(o["kind"] == "object" for o in scene["objects"]) == len(gt["objects"])
        stage = Usd.Stage.Open(str(out / clip.name / "scene.usdc"))  # reconstruct --usd, through the batch
        assert len(stage.GetPrimAtPath("/World/Objects").GetChildren()) == row["objects"]
    assert sorted(p.name for p in out.iterdir()) == [SUMMARY_NAME, "room_0", "room_1"]  # the stale partial is gone


def test_rerun_skips_finished_clips_and_redoes_a_half_written_one(local_batch, clips, capsys):
    import shutil

    out, _, bad = local_batch
    before = scene_files(out / "room_0")
    shutil.rmtree(out / "room_1")  # as if the run had been killed while writing it
    (out / ".room_1.partial-again").mkdir()
    assert main(["batch", str(clips[0]), str(clips[1]), "-o", str(out), *SMALL]) == 0
    table = capsys.readouterr().out
    assert "room_0" in table and "skipped" in table and "done" in table
    rows = {row["clip"]: row for row in json.loads((out / SUMMARY_NAME).read_text())["clips"]}
    assert rows["room_0"]["status"] == "skipped" and rows["room_1"]["status"] == "done"
    assert scene_files(out / "room_0") == before
    assert sorted(p.name for p in out.iterdir()) == [SUMMARY_NAME, "room_0", "room_1"]


def test_a_ctrl_c_the_batch_parent_swallows_still_stops_the_batch(clips, tmp_path, monkeypatch, capsys):
    """The batch threw its token away: after a swallowed Ctrl-C the parent went on handing out clips."""
    import backend.batch

    monkeypatch.setattr(backend.batch, "wait", swallowing_a_ctrl_c(backend.batch.wait))
    out = tmp_path / "out"
    assert main(["batch", str(clips[0]), str(clips[1]), "-o", str(out), "--workers", "1", *SMALL]) == 130
    assert "cancelled (interrupted)" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [SUMMARY_NAME]  # no scene, no partial folder


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")
def test_a_batch_stopped_while_a_worker_lies_dead_leaves_no_partial_folder(clips, tmp_path):
    """A worker killed outright (SIGKILL, the OOM killer) cannot remove its partial scene; when the
    batch stops before it notices the death, the batch removes it."""
    import multiprocessing
    import os
    import signal

    config = to_dict(load_config({"perception": {"engine": "ground_truth"}, "texture_size": 512, "max_faces": 2000}))

    def kill_the_worker_then_stop(kind, name, data):
        if kind == "progress" and any((tmp_path / "out").glob(f".{name}.partial-*")):
            (worker,) = multiprocessing.active_children()
            os.kill(worker.pid, signal.SIGKILL)
            worker.join()
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch([Clip(clips[0].name, clips[0])], tmp_path / "out", config, events=kill_the_worker_then_stop)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [SUMMARY_NAME]


def test_clip_lists_and_names(tmp_path):
    (tmp_path / "a" / "room").mkdir(parents=True)
    (tmp_path / "b" / "room").mkdir(parents=True)
    (tmp_path / "b" / "kitchen.mp4").write_bytes(b"")
    listing = tmp_path / "b" / "clips.txt"
    listing.write_text("# tonight\nkitchen.mp4\n\nroom\n")
    assert [(c.name, c.path) for c in clips_from([], str(listing))] == [
        ("kitchen", tmp_path / "b" / "kitchen.mp4"), ("room", tmp_path / "b" / "room")]
    with pytest.raises(Fire3DError, match="both be written to <OUT_ROOT>/room"):
        clips_from([str(tmp_path / "a" / "room")], str(listing))
    with pytest.raises(Fire3DError, match="cannot be read"):
        clips_from([], str(tmp_path / "missing.txt"))
    with pytest.raises(Fire3DError, match="no clips given"):
        clips_from([])


def test_ray_tasks_write_the_same_scenes_as_local_workers(local_batch, clips, tmp_path):
    import shutil
    import tempfile

    ray = pytest.importorskip("ray")
    ray_dir = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    try:
        ray.init(num_cpus=2, include_dashboard=False, object_store_memory=80 * 1024 * 1024,
                 _temp_dir=ray_dir, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}})
    except Exception as exc:  # no room for a local Ray on this machine: nothing to test
        pytest.skip(f"a local Ray cannot start here: {exc}")
    try:
        out = tmp_path / "ray_out"
        config = load_config({"perception": {"engine": "ground_truth"}, "texture_size": 512, "max_faces": 2000,
                              "usd": "usdc"})
        results = run_batch([Clip("room_0", clips[0]), Clip("missing", tmp_path / "missing")], out, to_dict(config),
                            ray_address="auto")
    finally:
        ray.shutdown()
        shutil.rmtree(ray_dir, ignore_errors=True)
    assert [(r.clip, r.status) for r in results] == [("room_0", "done"), ("missing", "failed")]
    assert "missing" in results[1].message
    assert scene_files(out / "room_0") == scene_files(local_batch[0] / "room_0")


def test_ray_without_a_cluster_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    code = main(["batch", str(tmp_path / "missing_clip"), "-o", str(out), "--ray", "auto"])
    err = capsys.readouterr().err
    if "cannot connect to a Ray cluster" not in err:
        pytest.skip("a Ray cluster is running on this machine")
    assert code == 2 and "ray start --head" in err and "Traceback" not in err
    assert not out.exists()
