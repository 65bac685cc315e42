"""One configuration: every default written once, reachable from every front end, checked strictly."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from backend import config, settings
from backend.config import ReconstructConfig, load_config
from backend.errors import Fire3DError


def test_blender_copy_of_the_schema_is_identical(repo_root):
    """fire3d_blender/config_schema.json is what the backend says; regenerate it when this fails:
    build/venv-backend/bin/python -m backend config --schema > fire3d_blender/config_schema.json"""
    from backend.config_cli import schema_json

    assert (repo_root / "fire3d_blender" / "config_schema.json").read_text() == schema_json()


def test_one_default_per_setting_across_cli_server_and_schema():
    from backend.cli import build_parser

    args = build_parser().parse_args(["reconstruct", "clip", "-o", "out"])
    assert config.from_arguments(args) == ReconstructConfig()  # the CLI adds no defaults of its own
    assert load_config({}) == ReconstructConfig()  # nor does the server's options
    flat = config.schema()
    assert flat["meshing.max_faces"]["default"] == ReconstructConfig().meshing.max_faces == 5000
    assert flat["meshing.texture_size"]["choices"] == [512, 1024, 2048]
    assert all(entry["help"] for entry in flat.values()), [p for p, e in flat.items() if not e["help"]]


def test_every_setting_is_a_flag_and_the_aliases_agree():
    from backend.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["reconstruct", "clip", "-o", "out", "--perception.min-object-points", "80",
                              "--resize", "160x120", "--max-faces", "3000", "--no-settle",
                              "--reconstruction.engine", "geometric", "--capture.depth-max", "none"])
    cfg = config.from_arguments(args)
    assert cfg.perception.min_object_points == 80
    assert cfg.capture.resize == (160, 120)
    assert cfg.meshing.max_faces == 3000
    assert cfg.export.settle is False
    assert cfg.reconstruction.engine == "geometric"
    assert cfg.capture.depth_max is None
    width_only = config.from_arguments(parser.parse_args(["capture", "clip", "-o", "out", "--resize", "320"]))
    assert width_only.capture.resize == 320  # capture and reconstruct read --resize the same way


def test_config_file_and_flags_merge_flags_last(tmp_path):
    from backend.cli import build_parser

    path = tmp_path / "settings.json"
    path.write_text(json.dumps({"meshing": {"max_faces": 2000, "texture_size": 512}, "max_frames": 30}))
    args = build_parser().parse_args(["reconstruct", "clip", "-o", "out", "--config", str(path), "--max-faces", "4000"])
    cfg = config.from_arguments(args)
    assert (cfg.meshing.max_faces, cfg.meshing.texture_size, cfg.capture.max_frames) == (4000, 512, 30)


@pytest.mark.parametrize("overrides, phrases", [
    ({"meshing": {"texture_size": 999}}, ["meshing.texture_size", "999", "512, 1024, 2048"]),
    ({"meshing": {"max_faces": 10}}, ["meshing.max_faces", "between 100 and 1000000"]),
    ({"capture": {"stride": 0}}, ["capture.stride", "at least 1"]),
    ({"reconstruction": {"resolution": 0}}, ["reconstruction.resolution", "between 8 and 256"]),
    ({"capture": {"resize": 0}}, ["capture.resize", "between 16 and 8192"]),
    ({"meshing": {"max_faces": "many"}}, ["meshing.max_faces", "'many'", "int"]),
    ({"meshing": {"max_faces": True}}, ["meshing.max_faces"]),
    ({"perception": {"voxel_size": float("nan")}}, ["perception.voxel_size", "finite"]),
    ({"meshing": {"max_face": 10}}, ["unknown option", "meshing.max_face", "meshing.max_faces"]),
    ({"meshing": 5}, ["meshing", "object of settings"]),
    ({"engine": "neural"}, ["engine", "'auto', 'geometric', 'learned'"]),
])
def test_bad_settings_name_the_field_and_what_it_accepts(overrides, phrases):
    with pytest.raises(Fire3DError) as info:
        load_config(overrides)
    for phrase in phrases:
        assert phrase in str(info.value), str(info.value)


def test_resolved_configuration_round_trips_through_json():
    cfg = load_config({"resize": [320, 240], "perception": {"engine": "ground_truth"}, "max_faces": 2500})
    again = settings.from_dict(ReconstructConfig, json.loads(json.dumps(settings.to_dict(cfg))))
    assert again == cfg
    assert (again.capture.resize, again.perception.engine, again.meshing.max_faces) == ((320, 240), "ground_truth",
                                                                                       2500)


def test_an_unknown_engine_lists_the_registered_ones(tmp_path):
    from backend.perception.engines import ENGINES as PERCEPTION
    from backend.pipeline import reconstruct_scene
    from backend.reconstruction.engines import ENGINES as RECONSTRUCTION

    with pytest.raises(Fire3DError, match="no perception engine called 'sam3d'.*geometric, ground_truth"):
        PERCEPTION.load("sam3d")
    assert RECONSTRUCTION.names()[0] == "geometric"
    with pytest.raises(Fire3DError, match="needs a checkpoint folder"):
        reconstruct_scene(tmp_path, tmp_path / "out", load_config({"engine": "learned"}))
    assert not (tmp_path / "out").exists()


def test_auto_engine_is_geometric_without_a_checkpoint_and_says_why():
    from backend.engines import choose_engines

    choice = choose_engines(load_config({}))
    assert (choice.perception, choice.reconstruction, choice.name) == ("geometric", "geometric", "geometric")
    assert "no learned checkpoint" in choice.reason
    gt = choose_engines(load_config({"perception": {"engine": "ground_truth"}}))
    assert (gt.perception, gt.name) == ("ground_truth", "geometric")


def test_a_reader_with_a_missing_dependency_is_an_error_that_names_it(monkeypatch, tmp_path):
    from backend.capture import readers

    for name in [m for m in sys.modules if m.startswith("backend.capture.") and m != "backend.capture.readers"]:
        monkeypatch.delitem(sys.modules, name)  # imported again below, without OpenCV
    monkeypatch.setitem(sys.modules, "cv2", None)  # as if opencv-python were not installed
    before = set(sys.modules)
    try:
        with pytest.raises(Fire3DError, match="capture reader cannot load: the Python package 'cv2' is missing"):
            readers.detect_format(tmp_path)
    finally:
        for name in set(sys.modules) - before:  # nothing imported without OpenCV outlives the test
            del sys.modules[name]


def test_every_command_is_registered_and_none_is_skipped():
    from backend.cli import COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)


def test_scene_json_records_the_resolved_configuration(tmp_path, repo_root):
    """The CLI end to end: flags and a config file reach the job, and scene.json records all of it."""
    from backend.eval.synth import generate_scene

    capture = generate_scene("sparse", 1, tmp_path / "cap", width=160, height=120, n_frames=12, n_objects=2)
    (tmp_path / "settings.json").write_text(json.dumps({"meshing": {"texture_size": 512}}))
    out = tmp_path / "scene"
    result = subprocess.run([sys.executable, "-m", "backend", "reconstruct", str(capture), "-o", str(out),
                             "--config", str(tmp_path / "settings.json"), "--max-faces", "1500",
                             "--perception.min-object-points", "30", "--no-scene-glb"],
                            cwd=repo_root, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    scene = json.loads((out / "scene.json").read_text())
    recorded = settings.from_dict(ReconstructConfig, scene["config"])
    assert recorded.meshing.texture_size == 512 and recorded.meshing.max_faces == 1500
    assert recorded.perception.min_object_points == 30 and recorded.export.scene_glb is False
    assert scene["engine"] == "geometric" and "no learned checkpoint" in scene["engine_reason"]
    assert not Path(out / "scene.glb").exists()
