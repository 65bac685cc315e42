"""bpy-free side of the extension: protocol, scene.json reader, GLB reader, backend client.

The client is tested against real processes: the real backend server, and small scripts
standing in for the backend interpreter that crash, hang or ignore a cancel on purpose.
"""

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import BACKEND_PYTHON, REPO, misbehaving_backend, reference_world_vertices

from fire3d_blender import backend_client, glb, protocol, setup_env
from fire3d_blender.scene_format import SceneFormatError, read_scene


def run_job(job: backend_client.ReconstructionJob, limit_s: float = 60.0) -> list[dict]:
    job.start()
    events, deadline = [], time.monotonic() + limit_s
    while not job.finished:
        assert time.monotonic() < deadline, f"job did not end; events so far: {events}"
        events.extend(job.wait(0.5))
    return events


def test_protocol_lines_round_trip_and_refuse_garbage():
    message = protocol.reconstruct(7, "/clips/room.mp4", "/jobs/room", {"engine": "geometric"})
    line = protocol.encode(message)
    assert line.endswith("\n") and line.count("\n") == 1
    assert json.loads(line) == message
    assert protocol.decode('{"id": 7, "event": "done", "scene": "/jobs/room/scene.json"}')["event"] == "done"
    with pytest.raises(protocol.ProtocolError):
        protocol.decode("Loading model weights...")
    with pytest.raises(protocol.ProtocolError):
        protocol.decode('{"op": "cancel"}')
    with pytest.raises(ValueError):
        protocol.encode({"fraction": float("nan")})


def test_scene_reader_matches_scene_json(handmade_scene):
    manifest = read_scene(handmade_scene)
    raw = json.loads((handmade_scene / "scene.json").read_text())
    assert [o.id for o in manifest.objects] == [o["id"] for o in raw["objects"]]
    assert manifest.clip_name == "test_room"
    assert manifest.timings_s["total"] == pytest.approx(0.65)
    background = [o for o in manifest.objects if o.kind == "background"]
    assert len(background) == 1 and not background[0].physics.dynamic
    compound = next(o for o in manifest.objects if o.physics.collision == "convex_decomposition")
    assert len(compound.physics.collision_parts) == 2


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda s: s.update(version=2), "version 2"),
        (lambda s: s.update(format="something-else"), "not a FIRE3D scene"),
        (lambda s: s["objects"][1].update(kind="background", physics={"dynamic": False}), "exactly one background"),
        (lambda s: s["objects"][1].update(pose=np.diag([2.0, 1, 1, 1]).tolist()), "rigid"),
        (lambda s: s["objects"][1]["physics"].update(collision="sphere"), "collision must be one of"),
        (lambda s: s["objects"][1].update(mesh="objects/missing.glb"), "objects/missing.glb"),
    ],
)
def test_scene_reader_refuses_bad_scenes_with_a_message(handmade_scene, tmp_path, edit, expected):
    broken = tmp_path / "scene"
    shutil.copytree(handmade_scene, broken)
    data = json.loads((broken / "scene.json").read_text())
    edit(data)
    (broken / "scene.json").write_text(json.dumps(data))
    with pytest.raises(SceneFormatError, match=expected) as info:
        read_scene(broken)
    assert str(broken / "scene.json") in str(info.value)


def test_glb_reader_gives_object_frame_geometry_and_textures(handmade_scene):
    reference = reference_world_vertices(handmade_scene)
    for entry in read_scene(handmade_scene).objects:
        mesh = glb.read_glb(handmade_scene / entry.mesh)
        world = mesh.vertices @ entry.pose[:3, :3].T + entry.pose[:3, 3]
        np.testing.assert_allclose(world, reference[entry.id], atol=1e-5)
        assert mesh.triangles.max() < len(mesh.vertices) and mesh.uvs.shape == (len(mesh.vertices), 2)
        material = mesh.materials[0]
        assert material.base_color_texture.data[:8] == b"\x89PNG\r\n\x1a\n"
        assert material.metallic_roughness_texture is not None
    # the object frame has its origin at the bottom: the lowest vertex of an object is at z = 0
    first = glb.read_glb(handmade_scene / "objects/obj_001.glb")
    assert first.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-6)


def test_glb_reader_refuses_a_file_that_is_not_glb(tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"not a glb at all, just text")
    with pytest.raises(glb.GLBError, match="broken.glb"):
        glb.read_glb(bad)


@pytest.fixture
def real_backend():
    if not BACKEND_PYTHON.is_file():
        pytest.skip("backend environment missing; run scripts/setup.sh")
    process = backend_client.BackendProcess(BACKEND_PYTHON, REPO)
    yield process
    process.stop()


def test_real_backend_reports_versions_and_device(real_backend):
    info = real_backend.request_version(timeout_s=120)
    assert info["python"].startswith("3.")
    assert info["torch"] and info["open3d"]
    assert info["device"] in ("cpu", "cuda")


def test_real_backend_error_reaches_the_client_and_leaves_no_folder(real_backend, tmp_path):
    output = tmp_path / "jobs" / "room"
    job = backend_client.ReconstructionJob(real_backend, tmp_path / "no_such_clip.mp4", output, {})
    events = run_job(job)
    assert events[-1]["event"] == "error" and events[-1]["code"] == "bad_input"
    assert "no_such_clip.mp4" in events[-1]["message"]
    assert not output.exists() and not partial_folders(output)
    assert real_backend.running  # an error ends the job, not the backend


def test_crashing_backend_becomes_an_error_with_its_last_words(tmp_path):
    crash = misbehaving_backend(tmp_path, "crash", 'sys.stdin.readline()\nprint("CUDA driver exploded", '
                                "file=sys.stderr)\nsys.exit(3)")
    job = backend_client.ReconstructionJob(backend_client.BackendProcess(crash), tmp_path, tmp_path / "out", {})
    events = run_job(job)
    assert [e["event"] for e in events] == ["error"]
    assert events[0]["code"] == "backend_crashed"
    assert "exit code 3" in events[0]["message"] and "CUDA driver exploded" in events[0]["message"]


def test_silent_backend_counts_as_hung_and_is_stopped(tmp_path):
    hang = misbehaving_backend(tmp_path, "hang", 'print("loading...", file=sys.stderr, flush=True)\ntime.sleep(600)')
    process = backend_client.BackendProcess(hang)
    job = backend_client.ReconstructionJob(process, tmp_path, tmp_path / "out", {}, hang_timeout_s=1.5)
    events = run_job(job)
    assert events[-1]["code"] == "backend_hung"
    assert "did not answer for 2 s" in events[-1]["message"] and "loading..." in events[-1]["message"]
    assert not process.running


def announcing_backend(tmp_path: Path, name: str, then: str) -> Path:
    """A stand-in that takes one request, makes its temporary job folder with a half-written GLB,
    announces it (``started``) as the real server does, then runs ``then``."""
    body = (
        "request = json.loads(sys.stdin.readline())\n"
        "out = request['output']\n"
        f"partial = os.path.join(os.path.dirname(out), '.' + os.path.basename(out) + '.partial-{name}')\n"
        "os.makedirs(os.path.join(partial, 'objects'))\n"
        "open(os.path.join(partial, 'objects', 'obj_000.glb'), 'wb').write(b'half')\n"
        "print(json.dumps({'id': request['id'], 'event': 'started', 'partial': partial}), flush=True)\n"
        + then
    )
    return misbehaving_backend(tmp_path, name, body)


def test_cancel_kills_a_backend_that_ignores_it_and_removes_its_folder(tmp_path):
    stubborn = announcing_backend(tmp_path, "stubborn", (
        "print(json.dumps({'id': request['id'], 'event': 'progress', 'stage': 'perception', 'fraction': 0.2}),"
        " flush=True)\n"
        "time.sleep(600)"))
    output = tmp_path / "jobs" / "room"
    output.parent.mkdir()
    process = backend_client.BackendProcess(stubborn)
    job = backend_client.ReconstructionJob(process, tmp_path, output, {}, cancel_grace_s=1.0)
    job.start()
    while job.stage != "perception":
        job.wait(0.5)
    assert partial_folders(output)
    job.cancel()
    events = run_job_rest(job)
    assert events[-1]["code"] == "cancelled"
    assert not process.running
    assert not output.exists() and not partial_folders(output)


def partial_folders(output: Path) -> list[Path]:
    return sorted(output.parent.glob(f".{output.name}.partial-*")) if output.parent.is_dir() else []


def test_client_removes_only_the_folder_the_backend_announced(tmp_path):
    """A backend that dies mid-job: its announced temporary folder goes, a look-alike the user made stays."""
    dying = announcing_backend(tmp_path, "dying", "sys.exit(9)")
    output = tmp_path / "jobs" / "room"
    output.parent.mkdir()
    users = output.parent / f".{output.name}.partial-mine"
    users.mkdir()
    (users / "notes.txt").write_text("keep me")
    events = run_job(backend_client.ReconstructionJob(backend_client.BackendProcess(dying), tmp_path, output, {}))
    assert events[-1]["code"] == "backend_crashed"
    assert partial_folders(output) == [users] and (users / "notes.txt").read_text() == "keep me"


def run_job_rest(job, limit_s: float = 30.0) -> list[dict]:
    events, deadline = [], time.monotonic() + limit_s
    while not job.finished:
        assert time.monotonic() < deadline
        events.extend(job.wait(0.5))
    return events


def test_missing_interpreter_is_a_clear_error(tmp_path):
    process = backend_client.BackendProcess(tmp_path / "nowhere" / "python")
    with pytest.raises(backend_client.BackendError, match="Set up backend"):
        process.start()


def test_default_interpreter_is_the_backend_environment_beside_the_extension(tmp_path):
    assert backend_client.default_backend_python(tmp_path) is None
    venv_python = tmp_path / "build" / "venv-backend" / "bin" / "python"
    venv_python.parent.mkdir(parents=True)
    venv_python.write_text("")
    assert backend_client.default_backend_python(tmp_path) == venv_python
    assert Path(backend_client.EXTENSION_DIR / "blender_manifest.toml").is_file()


def test_extension_root_and_bpy_free_modules_import_without_bpy():
    """pytest and the backend's Python import these without Blender (DESIGN: no bpy at import)."""
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('fire3d_root', {str(REPO / '__init__.py')!r},"
        f" submodule_search_locations=[{str(REPO)!r}])\n"
        "root = importlib.util.module_from_spec(spec)\n"
        "sys.modules['fire3d_root'] = root\n"
        "spec.loader.exec_module(root)\n"
        "import fire3d_root.fire3d_blender.backend_client, fire3d_root.fire3d_blender.scene_format\n"
        "import fire3d_root.fire3d_blender.glb, fire3d_root.fire3d_blender.setup_env\n"
        "assert 'bpy' not in sys.modules and callable(root.register)\n"
    )
    if not BACKEND_PYTHON.is_file():
        pytest.skip("backend environment missing; run scripts/setup.sh")
    result = subprocess.run([str(BACKEND_PYTHON), "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_set_up_backend_installs_the_pinned_requirements_or_says_what_is_missing(tmp_path):
    steps = dict(setup_env.setup_steps(REPO))
    assert steps["installing the backend packages"][-2:] == ["-r", str(REPO / "requirements" / "backend.txt")]
    assert steps["creating the environment"][-1] == str(REPO / "build" / "venv-backend")
    with pytest.raises(FileNotFoundError, match="requirements/backend.txt is missing"):
        setup_env.setup_steps(tmp_path)


def test_a_job_waiting_on_its_capture_check_is_not_hung_and_goes_on_when_told(tmp_path):
    """While a person reads the capture check's findings no hang timeout runs; Go on sends ``continue``."""
    waiting = announcing_backend(tmp_path, "waiting", (
        "print(json.dumps({'id': request['id'], 'event': 'check', 'waiting': True,"
        " 'report': {'ok': False, 'findings': [{'severity': 'problem', 'message': 'turned on the spot',"
        " 'advice': 'move sideways'}]}}), flush=True)\n"
        "answer = json.loads(sys.stdin.readline())\n"
        "print(json.dumps({'id': request['id'], 'event': 'error', 'code': 'test', 'message': answer['op']}),"
        " flush=True)\n"
        "time.sleep(600)"))
    process = backend_client.BackendProcess(waiting)
    job = backend_client.ReconstructionJob(process, tmp_path, tmp_path / "jobs" / "room", {}, hang_timeout_s=1.0)
    (tmp_path / "jobs").mkdir()
    job.start()
    deadline = time.monotonic() + 30
    while not job.waiting:
        assert time.monotonic() < deadline
        job.wait(0.2)
    time.sleep(2.5)  # longer than the hang timeout
    assert job.wait(0.2) == [] and not job.finished and process.running
    job.go_on()
    events = run_job_rest(job)
    assert events[-1]["code"] == "test" and events[-1]["message"] == "continue"
    process.kill()
