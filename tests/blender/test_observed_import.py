"""Seen vs guessed in Blender: the GLB's ``_OBSERVED`` arrives as the colour attribute ``fire3d_observed``
(white seen, black completed) and scene.json's share as a custom property."""

import numpy as np

bpy = __import__("pytest").importorskip("bpy")


def test_observed_attribute_and_share_are_imported(bpy_scene, exported_scene):
    assert bpy.ops.fire3d.import_scene(directory=str(exported_scene)) == {"FINISHED"}
    objects = [o for o in bpy_scene.objects if o.get("fire3d_kind") == "object"]
    assert objects
    for obj in objects:
        mesh = obj.data
        attribute = mesh.color_attributes["fire3d_observed"]
        assert attribute.domain == "POINT" and attribute.data_type == "FLOAT_COLOR"
        colours = np.zeros(len(mesh.vertices) * 4, np.float32)
        attribute.data.foreach_get("color", colours)
        colours = colours.reshape(-1, 4)
        z = np.zeros(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", z)
        z = z.reshape(-1, 3)[:, 2]
        top = z > (z.max() + z.min()) / 2
        # The exporter marked the top half seen: white there, black below.
        np.testing.assert_array_equal(colours[:, 0], top.astype(np.float32))
        assert 0.0 < obj["fire3d_observed_share"] < 1.0


def test_how_far_export_set_an_object_down_is_a_custom_property(bpy_scene, exported_scene, tmp_path):
    """A piece seen in mid-air and set down on the floor says so: scene.json's settle offset arrives
    on the object, so an artist can find what export moved."""
    import json
    import shutil

    scene_dir = tmp_path / "scene"
    shutil.copytree(exported_scene, scene_dir)
    manifest = json.loads((scene_dir / "scene.json").read_text())
    moved = next(e for e in manifest["objects"] if e["kind"] == "object")
    moved["settle_offset_m"] = [0.0, 0.0, -0.42]
    (scene_dir / "scene.json").write_text(json.dumps(manifest))
    assert bpy.ops.fire3d.import_scene(directory=str(scene_dir)) == {"FINISHED"}
    by_id = {o["fire3d_id"]: o for o in bpy_scene.objects if o.get("fire3d_kind") == "object"}
    assert list(by_id[moved["id"]]["fire3d_settle_offset_m"]) == [0.0, 0.0, -0.42]
    still = [o for i, o in by_id.items() if i != moved["id"]]
    assert still and all(abs(o["fire3d_settle_offset_m"][2]) < 0.1 for o in still)
