"""Exported objects rest in Blender's rigid-body world: neighbours whose collision shapes overlap
neither fly apart nor fall through each other (physics.glued_to, FIXED constraints)."""

import json
import subprocess
from pathlib import Path

import bpy
import pytest
from conftest import BACKEND_PYTHON, REPO


def exported(kind: str, out: Path) -> Path:
    if not BACKEND_PYTHON.is_file():
        pytest.skip(f"backend environment missing at {BACKEND_PYTHON}; run scripts/setup.sh")
    result = subprocess.run([str(BACKEND_PYTHON), str(Path(__file__).parent / "physics_scenes.py"), kind, str(out)],
                            cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out


def import_and_simulate(extension, scene, folder: Path, frames: int = 120) -> dict[str, float]:
    bpy.ops.fire3d.import_scene(directory=str(folder))
    objects = [o for o in scene.objects if o.get("fire3d_kind") == "object"]
    return extension.fire3d_blender.physics.rest_check(scene, objects, frames)


def test_an_armchairs_back_cut_from_its_seat_stays_on_it(extension, bpy_scene, tmp_path):
    folder = exported("fragments", tmp_path / "fragments")
    entries = {e["id"]: e for e in json.loads((folder / "scene.json").read_text())["objects"]}
    assert entries["obj_000"]["physics"]["glued_to"] == ["obj_001"]
    moved = import_and_simulate(extension, bpy_scene, folder)
    assert max(moved.values()) < 0.02, moved
    constraint = bpy_scene.rigidbody_world.constraints.objects[0].rigid_body_constraint
    assert constraint.type == "FIXED" and constraint.disable_collisions
    assert {constraint.object1["fire3d_id"], constraint.object2["fire3d_id"]} == {"obj_000", "obj_001"}


def test_without_the_glue_the_back_is_thrown_off_its_seat(extension, bpy_scene, tmp_path):
    """What the glue is for: the same scene with ``glued_to`` removed does not rest."""
    folder = exported("fragments", tmp_path / "fragments")
    manifest = json.loads((folder / "scene.json").read_text())
    for entry in manifest["objects"]:
        entry["physics"].pop("glued_to", None)
    (folder / "scene.json").write_text(json.dumps(manifest))
    moved = import_and_simulate(extension, bpy_scene, folder)
    assert max(moved.values()) > 0.02, moved


def test_two_crates_seen_overlapping_are_parted_by_millimetres_and_stay_put(extension, bpy_scene, tmp_path):
    folder = exported("shallow", tmp_path / "shallow")
    entries = {e["id"]: e for e in json.loads((folder / "scene.json").read_text())["objects"]}
    assert all("glued_to" not in e["physics"] for e in entries.values())
    assert max(sum(v * v for v in e["settle_offset_m"]) ** 0.5 for e in entries.values()) < 0.01
    moved = import_and_simulate(extension, bpy_scene, folder)
    assert max(moved.values()) < 0.02, moved


def test_a_discarded_import_takes_its_glue_with_it(extension, bpy_scene, tmp_path):
    folder = exported("fragments", tmp_path / "fragments")
    before = set(bpy.data.objects.keys()), set(bpy.data.collections.keys())
    job, _ = extension.fire3d_blender.importer.import_scene_folder(bpy_scene, folder)
    assert any(o.rigid_body_constraint for o in bpy.data.objects)
    job.discard()
    assert (set(bpy.data.objects.keys()), set(bpy.data.collections.keys())) == before
