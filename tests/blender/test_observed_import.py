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
