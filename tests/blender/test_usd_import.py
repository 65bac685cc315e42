"""The USD stage in Blender's own USD importer (real bpy 5.0.1), against the extension's GLB import.

The stage is written by the real command (``python -m backend export usd``) from a scene the real
exporter wrote; the same scene is imported through the extension (one GLB per object, placed by
scene.json's pose). Both must put every vertex within 1 mm of each other and carry the same
base-colour and metallic-roughness pixels.
"""

import subprocess

import numpy as np
import pytest
from conftest import BACKEND_PYTHON, REPO

bpy = pytest.importorskip("bpy")


def world_vertices(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    matrix = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]


def upstream_image(socket):
    """The pixels of the image texture feeding ``socket`` (through any converter nodes), and the node path."""
    node, path = socket.links[0].from_node, []
    while node.type != "TEX_IMAGE":
        path.append(node.type)
        node = next(i for i in node.inputs if i.is_linked).links[0].from_node
    image = node.image
    return np.asarray(image.pixels[:], dtype=np.float32).reshape(image.size[1], image.size[0], -1)[..., :3], path


def loop_uvs(obj) -> np.ndarray:
    uv = np.empty(len(obj.data.loops) * 2)
    obj.data.uv_layers.active.data.foreach_get("uv", uv)
    return uv.reshape(-1, 2)


def material_pixels(obj) -> dict:
    tree = obj.active_material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    return {name: upstream_image(bsdf.inputs[name])[0] for name in ("Base Color", "Roughness", "Metallic")}


def scene_meshes(names) -> dict:
    return {o.name: o for o in bpy.data.objects if o.type == "MESH" and o.name in names}


def clear_all() -> None:
    for datablocks in (bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.images, bpy.data.collections):
        for block in list(datablocks):
            datablocks.remove(block)


def test_usd_import_matches_the_glb_import(bpy_scene, exported_scene, tmp_path):
    import json

    stage = tmp_path / "room.usdc"
    result = subprocess.run([str(BACKEND_PYTHON), "-m", "backend", "export", "usd", str(exported_scene),
                             "-o", str(stage)], cwd=REPO, capture_output=True, text=True)
    if "needs usd-core" in result.stderr:
        pytest.skip(result.stderr.strip())
    assert result.returncode == 0, result.stderr
    names = [o["name"] for o in json.loads((exported_scene / "scene.json").read_text())["objects"]]

    assert bpy.ops.fire3d.import_scene(directory=str(exported_scene)) == {"FINISHED"}
    glb = {name: (world_vertices(o), loop_uvs(o), material_pixels(o)) for name, o in scene_meshes(names).items()}
    assert sorted(glb) == sorted(names)
    clear_all()

    assert bpy.ops.wm.usd_import(filepath=str(stage)) == {"FINISHED"}
    usd = scene_meshes(names)
    assert sorted(usd) == sorted(names)  # one Blender object per USD object, named as in scene.json
    for name, obj in usd.items():
        vertices, uvs, pixels = glb[name]
        np.testing.assert_allclose(world_vertices(obj), vertices, atol=1e-3, err_msg=name)
        np.testing.assert_allclose(loop_uvs(obj), uvs, atol=1e-6, err_msg=name)
        bsdf = next(n for n in obj.active_material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
        assert upstream_image(bsdf.inputs["Roughness"])[1] == ["SEPARATE_COLOR"]
        assert bsdf.inputs["Roughness"].links[0].from_socket.name == "Green"
        assert bsdf.inputs["Metallic"].links[0].from_socket.name == "Blue"
        for socket, expected in pixels.items():
            np.testing.assert_array_equal(material_pixels(obj)[socket], expected, err_msg=f"{name} {socket}")
