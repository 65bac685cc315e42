"""Fixtures for the Blender-side tests (run in build/venv-blender with the real bpy 5.0.1).

The extension is enabled the way Blender enables add-ons, under the module name
``fire3d_test`` (a symlink to the repository, whatever the checkout's folder is called), so
its relative imports and preferences work as in an installed copy. Scene folders come from
the backend environment (trimesh and the real exporter live there), through
``backend_helpers.py``.
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BACKEND_PYTHON = REPO / "build" / "venv-backend" / "bin" / "python"
ALIAS = "fire3d_test"
# Blender's user resources for this test session: inside the repository's ignored build area
# (never the home directory), fresh per session so no state is shared between runs.
(REPO / "build" / "blender-user").mkdir(parents=True, exist_ok=True)
_TMP = Path(tempfile.mkdtemp(prefix="tests-", dir=REPO / "build" / "blender-user"))
os.environ["BLENDER_USER_RESOURCES"] = str(_TMP / "user")


def run_backend_helper(*args: str) -> subprocess.CompletedProcess:
    if not BACKEND_PYTHON.is_file():
        pytest.skip(f"backend environment missing at {BACKEND_PYTHON}; run scripts/setup.sh")
    return subprocess.run([str(BACKEND_PYTHON), str(Path(__file__).parent / "backend_helpers.py"), *args],
                          cwd=REPO, capture_output=True, text=True)


@pytest.fixture(scope="session")
def extension():
    """The enabled extension package (``fire3d_test``)."""
    import addon_utils

    alias_dir = _TMP / "addons"
    alias_dir.mkdir(exist_ok=True)
    if not (alias_dir / ALIAS).exists():
        (alias_dir / ALIAS).symlink_to(REPO, target_is_directory=True)
    sys.path.insert(0, str(alias_dir))

    def fail(exc):
        raise exc

    addon_utils.enable(ALIAS, default_set=True, handle_error=fail)
    yield sys.modules[ALIAS]
    addon_utils.disable(ALIAS, default_set=True, handle_error=fail)


@pytest.fixture
def bpy_scene(extension):
    """The current scene, emptied of everything a previous test left; yields the scene."""
    import bpy

    def clear():
        for datablocks in (bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.images,
                           bpy.data.collections, bpy.data.cameras, bpy.data.lights, bpy.data.actions):
            for block in list(datablocks):
                datablocks.remove(block)
        scene = bpy.context.scene
        if scene.rigidbody_world is not None:
            with bpy.context.temp_override(scene=scene):
                bpy.ops.rigidbody.world_remove()
        props = scene.fire3d
        props.error, props.stage, props.running, props.last_objects = "", "", False, -1

    clear()
    yield bpy.context.scene
    extension.fire3d_blender.jobs.stop_backend()
    clear()


@pytest.fixture(scope="session")
def handmade_scene() -> Path:
    """A settled room written with trimesh: boxes, cylinders, a box-shape and a compound object."""
    out = _TMP / "handmade_scene"
    result = run_backend_helper("make-scene", str(out), "--objects", "6", "--texture", "64")
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="session")
def exported_scene() -> Path:
    """A room written by the real exporter (backend.export.write_scene), settled by it."""
    out = _TMP / "exported_scene"
    result = run_backend_helper("make-exported-scene", str(out), "--objects", "8", "--texture", "32")
    if result.returncode == 3:
        pytest.skip(result.stderr.strip())
    assert result.returncode == 0, result.stderr
    return out


def reference_world_vertices(scene_dir: Path) -> dict:
    """World-space vertices of every object, read from the GLBs by trimesh (independent of the importer)."""
    import numpy as np

    out = scene_dir.parent / f"{scene_dir.name}_world_vertices.npz"
    if not out.exists():
        result = run_backend_helper("world-vertices", str(scene_dir), str(out))
        assert result.returncode == 0, result.stderr
    with np.load(out) as data:
        return {key: data[key] for key in data.files}


def misbehaving_backend(tmp_path: Path, name: str, body: str) -> Path:
    """An executable that stands in for the backend interpreter and misbehaves on purpose.

    It is a real process (a Python script run by this interpreter) that the client starts
    exactly like ``<python> -m backend.server``; ``body`` runs with ``sys``/``json``/``time``/``os``
    imported and the arguments ignored.
    """
    path = tmp_path / name
    path.write_text(f"#!{sys.executable}\nimport json, os, sys, time\n{body}\n")
    path.chmod(0o755)
    return path


@pytest.fixture(scope="session")
def tmp_root() -> Path:
    return _TMP


@pytest.fixture(scope="session")
def synth_capture() -> Path:
    """A small generated benchmark capture (backend.eval.synth) for end-to-end runs of the real pipeline."""
    if not (REPO / "backend" / "pipeline.py").is_file():
        pytest.skip("backend.pipeline not available yet")
    if not BACKEND_PYTHON.is_file():
        pytest.skip(f"backend environment missing at {BACKEND_PYTHON}; run scripts/setup.sh")
    out = _TMP / "synth_capture"
    result = subprocess.run(
        [str(BACKEND_PYTHON), "-m", "backend.eval.synth", "--tier", "sparse", "--seed", "0", "-o", str(out),
         "--frames", "12", "--objects", "3", "--width", "160", "--height", "120"],
        cwd=REPO, capture_output=True, text=True,
    )
    if "No module named backend.eval.synth" in result.stderr:
        pytest.skip("backend.eval.synth (benchmark capture generator) not available yet")
    assert result.returncode == 0, result.stderr
    return out


def pytest_sessionfinish(session, exitstatus):
    import shutil

    shutil.rmtree(_TMP, ignore_errors=True)  # the alias is a symlink: removed, never followed
