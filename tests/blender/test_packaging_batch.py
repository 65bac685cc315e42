"""The shipped forms: the extension zip (Blender's extension CLI) and the headless batch script.

Each runs in a fresh Python process with its own Blender user resources, as a user would.
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import BACKEND_PYTHON, REPO, reference_world_vertices

BLEND_REPORT = """
import bpy, json, sys
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1])
print("OTHERS " + json.dumps(sorted(o.name for o in bpy.data.objects if "fire3d_id" not in o and
                                    "fire3d_collision_part_of" not in o)))
objects = []
for obj in bpy.data.objects:
    if "fire3d_id" not in obj:
        continue
    co = [v.co[:] for v in obj.data.vertices]
    bsdf = obj.active_material.node_tree.nodes["Principled BSDF"]
    links = bsdf.inputs["Base Color"].links
    body = obj.rigid_body
    objects.append({"id": obj["fire3d_id"], "name": obj.name, "kind": obj["fire3d_kind"],
                    "matrix": [list(row) for row in obj.matrix_world], "co": co,
                    "base_color_image": bool(links) and links[0].from_node.type == "TEX_IMAGE"
                                        and links[0].from_node.image.packed_file is not None,
                    "body": [body.type, body.collision_shape, body.mass] if body else None})
print("REPORT " + json.dumps(objects))
"""


def fresh_env(tmp_path: Path) -> dict:
    return dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))


def blend_report(blend: Path, tmp_path: Path) -> tuple[dict, list[str]]:
    """The .blend's FIRE3D objects by id, and the names of every other object in it."""
    result = subprocess.run([sys.executable, "-c", BLEND_REPORT, str(blend)], capture_output=True, text=True,
                            env=fresh_env(tmp_path))
    assert result.returncode == 0, result.stderr
    lines = {line.split(" ", 1)[0]: line.split(" ", 1)[1] for line in result.stdout.splitlines()
             if line.startswith(("REPORT ", "OTHERS "))}
    return {entry["id"]: entry for entry in json.loads(lines["REPORT"])}, json.loads(lines["OTHERS"])


def check_blend_matches_scene(blend: Path, scene_dir: Path, tmp_path: Path,
                              others: tuple[str, ...] = ("FIRE3D camera", "FIRE3D sun")) -> None:
    """Every scene object is in the .blend where scene.json puts it, and besides them only ``others``
    (never Blender's default cube, camera and light)."""
    report, other_names = blend_report(blend, tmp_path)
    assert other_names == sorted(others)
    scene = json.loads((scene_dir / "scene.json").read_text())
    reference = reference_world_vertices(scene_dir)
    assert sorted(report) == sorted(entry["id"] for entry in scene["objects"])
    for entry in scene["objects"]:
        obj = report[entry["id"]]
        assert obj["name"] == entry["name"]
        matrix = np.array(obj["matrix"])
        world = np.array(obj["co"]) @ matrix[:3, :3].T + matrix[:3, 3]
        np.testing.assert_allclose(world, reference[entry["id"]], atol=1e-3)
        assert obj["base_color_image"]
        body_type, shape, mass = obj["body"]
        if entry["kind"] == "background":
            assert (body_type, shape) == ("PASSIVE", "MESH")
        else:
            assert body_type == "ACTIVE" and mass == pytest.approx(entry["physics"]["mass_kg"], rel=1e-5)


@pytest.mark.slow
def test_built_zip_validates_installs_and_its_operator_runs(tmp_path, handmade_scene):
    result = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--output-dir",
                             str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr + result.stdout  # build + validate by blender_ext.py
    zip_path = Path(result.stdout.strip().splitlines()[-1])
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "backend/server.py" in names
    assert not [n for n in names if n.startswith(("tests/", "build/", ".git", ".ci/")) or "__pycache__" in n]
    install = f"""
import bpy, sys
bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default", enable_on_install=True)
assert "bl_ext.user_default.fire3d" in bpy.context.preferences.addons.keys()
print("RESULT", bpy.ops.fire3d.import_scene(directory={str(handmade_scene)!r}),
      sum(1 for o in bpy.data.objects if "fire3d_id" in o))
"""
    result = subprocess.run([sys.executable, "-c", install], capture_output=True, text=True, env=fresh_env(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "RESULT {'FINISHED'} 7" in result.stdout
    installed = tmp_path / "user" / "extensions" / "user_default" / "fire3d"
    assert (installed / "backend" / "server.py").is_file() and not (installed / "tests").exists()


def run_batch(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "fire3d_blender" / "batch.py"), "--", *args],
                          capture_output=True, text=True, env=fresh_env(tmp_path), cwd=tmp_path)


@pytest.mark.slow
def test_batch_imports_a_scene_folder_into_a_blend_with_a_preview_and_a_rest_check(tmp_path, handmade_scene):
    blend, preview, report = tmp_path / "out" / "room.blend", tmp_path / "out" / "room.png", tmp_path / "rest.json"
    result = run_batch(tmp_path, "--scene", str(handmade_scene), "--output", str(blend), "--preview", str(preview),
                       "--rest-check", "60", "--rest-report", str(report))
    assert result.returncode == 0, result.stderr
    # saved where scene.json puts every object: the simulation ran, and the .blend is back at its start
    check_blend_matches_scene(blend, handmade_scene, tmp_path)
    assert preview.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    moved = json.loads(report.read_text())["moved_m"][str(handmade_scene)]
    objects = [e["name"] for e in json.loads((handmade_scene / "scene.json").read_text())["objects"]
               if e["kind"] == "object"]
    assert sorted(moved) == sorted(objects)
    still = sum(distance < 0.02 for distance in moved.values())
    assert still >= 0.9 * len(moved) and f"{still} of {len(moved)} rigid bodies moved < 2 cm" in result.stdout


BASE_FILE = """
import bpy, sys
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.mesh.primitive_monkey_add()
bpy.context.active_object.name = "Stage prop"
camera = bpy.data.objects.new("Shot camera", bpy.data.cameras.new("Shot camera"))
bpy.context.scene.collection.objects.link(camera)
bpy.context.scene.camera = camera
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[-1])
"""


@pytest.mark.slow
def test_batch_of_several_scenes_starts_each_from_the_base_file(tmp_path, handmade_scene, exported_scene):
    base = tmp_path / "base.blend"
    made = subprocess.run([sys.executable, "-c", BASE_FILE, str(base)], capture_output=True, text=True,
                          env=fresh_env(tmp_path))
    assert made.returncode == 0, made.stderr
    out = tmp_path / "blends"
    result = run_batch(tmp_path, "--scene", str(handmade_scene), str(tmp_path / "not_a_scene"), str(exported_scene),
                       "--output", str(out), "--base", str(base))
    assert result.returncode == 1  # one of three failed; the other two were still saved
    assert "not_a_scene" in result.stderr and "2 of 3 clips saved" in result.stdout
    # The base file's own camera is kept and stays the scene camera, so only a sun is added (and the
    # exported scene's capture camera path, which that scene.json records).
    base_content = ("FIRE3D sun", "Shot camera", "Stage prop")
    check_blend_matches_scene(out / f"{handmade_scene.name}.blend", handmade_scene, tmp_path, others=base_content)
    check_blend_matches_scene(out / f"{exported_scene.name}.blend", exported_scene, tmp_path,
                              others=(*base_content, "FIRE3D exported_room camera"))
    assert not (out / "not_a_scene.blend").exists()


def test_batch_fails_with_the_backends_message(tmp_path):
    if not BACKEND_PYTHON.is_file():
        pytest.skip("backend environment missing; run scripts/setup.sh")
    result = run_batch(tmp_path, "--input", str(tmp_path / "missing_clip.mp4"), "--output", str(tmp_path / "x.blend"),
                       "--backend-python", str(BACKEND_PYTHON), "--job-folder", str(tmp_path / "jobs"))
    assert result.returncode == 1
    assert "missing_clip.mp4 does not exist" in result.stderr
    assert not (tmp_path / "x.blend").exists()


@pytest.mark.slow
def test_batch_end_to_end_on_a_generated_benchmark_capture(tmp_path, synth_capture):
    blend, jobs = tmp_path / "room.blend", tmp_path / "jobs"
    result = run_batch(tmp_path, "--input", str(synth_capture), "--output", str(blend), "--engine", "geometric",
                       "--texture-size", "512", "--max-faces", "2000", "--job-folder", str(jobs),
                       "--backend-python", str(BACKEND_PYTHON))
    assert result.returncode == 0, result.stderr[-3000:]
    (scene_dir,) = [p for p in jobs.iterdir() if not p.name.startswith(".")]
    # the capture's own camera path comes back and is the scene camera, so batch adds only a sun
    check_blend_matches_scene(blend, scene_dir, tmp_path, others=("FIRE3D sun", f"FIRE3D {synth_capture.name} camera"))
