"""Scene export: GLB files (object frame ↔ glTF +Y up), scene.json per DESIGN.md, physics."""

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from backend.errors import Fire3DError
from backend.export.config import PhysicsConfig
from backend.export.gltf import Z_UP_TO_GLTF, TexturedMesh, read_glb, write_mesh_glb
from backend.export.physics import object_physics, welded_mesh
from backend.export.plain_asset import asset_from_mesh, box_projected_uvs
from backend.export.scene_writer import load_object_glb, read_scene, write_scene
from backend.job import Job
from backend.settings import from_dict

REPO = Path(__file__).resolve().parent.parent
BLENDER_PYTHON = REPO / "build" / "venv-blender" / "bin" / "python"


def standing_box(extents) -> trimesh.Trimesh:
    """A box in the object frame: origin at its bottom centre."""
    box = trimesh.creation.box(extents)
    return box.apply_translation([0.0, 0.0, extents[2] / 2])


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, z]
    return T


def room_asset():
    """A closed 4 × 4 × 2.5 m room shell, faces towards its inside, floor at z = 0."""
    shell = standing_box([4.0, 4.0, 2.5])
    shell.invert()
    return asset_from_mesh(shell, np.eye(4), "background", kind="background", color=(200, 200, 190))


@pytest.fixture
def textured_mesh() -> TexturedMesh:
    """An asymmetric box (so axis mix-ups show) with random textures (so texel mix-ups show)."""
    vertices, faces, uvs = box_projected_uvs(standing_box([0.6, 0.3, 0.2]).apply_translation([0.05, -0.02, 0.0]))
    rng = np.random.default_rng(0)
    return TexturedMesh("object_007", vertices, faces, uvs, rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                        rng.integers(0, 256, (32, 32, 3), dtype=np.uint8))


@pytest.fixture
def small_scene(tmp_path):
    assets = [room_asset(),
              asset_from_mesh(standing_box([0.5, 0.4, 0.45]), pose(0.5, 0.2, 0.0, 0.4), "obj_000", confidence=0.9),
              asset_from_mesh(trimesh.creation.cylinder(0.15, 0.3).apply_translation([0, 0, 0.15]),
                              pose(-0.8, 0.5, 0.02), "obj_001", name="bin", confidence=0.7)]
    streamed = []
    scene_json = write_scene(assets, tmp_path / "scene", engine="geometric",
                             capture_info={"path": "/captures/room", "frames": 60},
                             timings={"perception": 1.5, "meshing": 0.5},
                             job=Job(on_object=lambda entry, files: streamed.append(entry)))
    return assets, scene_json, streamed


def _glb_json(path: Path) -> dict:
    data = path.read_bytes()
    length, _ = struct.unpack_from("<II", data, 12)
    return json.loads(data[20:20 + length])


def test_glb_round_trip_is_exact(tmp_path, textured_mesh):
    path = tmp_path / "obj.glb"
    write_mesh_glb(path, textured_mesh)
    (back,) = read_glb(path)
    assert back.name == "object_007"
    np.testing.assert_array_equal(back.vertices, textured_mesh.vertices)
    np.testing.assert_array_equal(back.faces, textured_mesh.faces)
    np.testing.assert_array_equal(back.uvs, textured_mesh.uvs)
    np.testing.assert_array_equal(back.base_color, textured_mesh.base_color)
    np.testing.assert_array_equal(back.metallic_roughness, textured_mesh.metallic_roughness)

    doc = _glb_json(path)
    position = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    gltf_vertices = textured_mesh.vertices @ Z_UP_TO_GLTF.T
    np.testing.assert_allclose(position["min"], gltf_vertices.min(axis=0), atol=1e-7)
    np.testing.assert_allclose(position["max"], gltf_vertices.max(axis=0), atol=1e-7)
    material = doc["materials"][0]["pbrMetallicRoughness"]
    assert material["metallicFactor"] == 1.0 and material["roughnessFactor"] == 1.0


def test_png_textures_decode_exactly_in_opencv_and_pillow():
    import io

    import cv2
    from PIL import Image

    from backend.export.gltf import _encode_png

    image = np.random.default_rng(0).integers(0, 256, (37, 53, 3), dtype=np.uint8)  # odd sizes, full range
    data = _encode_png(image, "noise")
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1], image)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")), image)


def test_trimesh_sees_the_gltf_axes_and_textures(tmp_path, textured_mesh):
    """glTF is +Y up: an object-frame point (x, y, z) appears at (x, z, −y), normals point outwards."""
    path = tmp_path / "obj.glb"
    write_mesh_glb(path, textured_mesh)
    (geometry,) = trimesh.load(path, force="scene", process=False).geometry.values()
    v = textured_mesh.vertices.astype(np.float64)
    expected = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]])
    np.testing.assert_allclose(geometry.vertices[geometry.faces], expected[textured_mesh.faces], atol=1e-7)
    centre = expected.mean(axis=0)
    outward = np.einsum("ij,ij->i", geometry.vertex_normals, geometry.vertices - centre)
    assert np.all(outward > 0)
    material = geometry.visual.material
    np.testing.assert_array_equal(np.asarray(material.baseColorTexture.convert("RGB")), textured_mesh.base_color)
    np.testing.assert_array_equal(np.asarray(material.metallicRoughnessTexture.convert("RGB")),
                                  textured_mesh.metallic_roughness)
    np.testing.assert_allclose(geometry.visual.uv[:, 1], 1.0 - textured_mesh.uvs[:, 1], atol=1e-6)  # trimesh flips v


def test_assembled_scene_glb_is_in_gltf_world(small_scene):
    assets, scene_json, _ = small_scene
    manifest = read_scene(scene_json)
    scene = trimesh.load(scene_json.parent / "scene.glb", force="scene", process=False)
    for asset, entry in zip(assets, manifest.objects):
        transform, geometry_name = scene.graph[entry.name]
        world = trimesh.transform_points(scene.geometry[geometry_name].vertices, transform)
        expected = trimesh.transform_points(asset.vertices.astype(np.float64), entry.pose) @ Z_UP_TO_GLTF.T
        np.testing.assert_allclose(world, expected, atol=1e-5)


@pytest.mark.slow
@pytest.mark.skipif(not BLENDER_PYTHON.exists(), reason="the Blender environment (build/venv-blender) is missing")
def test_blender_gltf_import_lands_in_the_object_frame(tmp_path, textured_mesh):
    path = tmp_path / "obj.glb"
    write_mesh_glb(path, textured_mesh)
    script = """
import json, sys
import bpy
import numpy as np
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[-1])
(ob,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
co = np.empty(len(ob.data.vertices) * 3)
ob.data.vertices.foreach_get("co", co)
M = np.array(ob.matrix_world)
bsdf = next(n for n in ob.active_material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
print("FIRE3D_JSON" + json.dumps({
    "name": ob.name, "vertices": (co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]).tolist(),
    "linked": [bsdf.inputs[k].is_linked for k in ("Base Color", "Roughness", "Metallic")]}))
"""
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(REPO / "build" / "blender-user"))
    result = subprocess.run([str(BLENDER_PYTHON), "-c", script, "--", str(path)], capture_output=True, text=True,
                            env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    imported = json.loads(result.stdout.split("FIRE3D_JSON", 1)[1].splitlines()[0])
    assert imported["name"] == "object_007"
    assert imported["linked"] == [True, True, True]
    ours = np.unique(np.round(textured_mesh.vertices.astype(np.float64), 6), axis=0)
    theirs = np.unique(np.round(np.asarray(imported["vertices"]), 6), axis=0)
    np.testing.assert_allclose(theirs, ours, atol=1e-6)


def test_scene_json_follows_design(small_scene):
    assets, scene_json, streamed = small_scene
    doc = json.loads(scene_json.read_text())
    assert set(doc) == {"format", "version", "units", "up", "engine", "capture", "timings_s", "objects"}
    assert (doc["format"], doc["version"], doc["units"], doc["up"], doc["engine"]) == (
        "fire3d-scene", 1, "meters", "+Z", "geometric")
    assert doc["capture"] == {"path": "/captures/room", "frames": 60, "leveling_rotation": np.eye(3).tolist(),
                              "leveling_translation": [0.0, 0.0, 0.0]}
    timings = doc["timings_s"]
    assert list(timings) == ["capture", "perception", "reconstruction", "meshing", "uv", "baking", "export", "total"]
    assert timings["perception"] == 1.5 and timings["export"] > 0
    assert timings["total"] == pytest.approx(2.0 + timings["export"])

    design_keys = {"id", "kind", "name", "mesh", "pose", "obb", "confidence", "physics"}
    physics_keys = {"dynamic", "mass_kg", "density_kg_m3", "friction", "restitution", "collision"}
    for asset, entry in zip(assets, doc["objects"]):
        assert design_keys <= set(entry) and set(entry["physics"]) == physics_keys
        assert set(entry["obb"]) == {"center", "rotation", "extents"}
        assert (scene_json.parent / entry["mesh"]).is_file()
        assert entry["confidence"] == pytest.approx(asset.confidence)
        settled = asset.pose.copy()
        settled[:3, 3] += entry["settle_offset_m"]
        np.testing.assert_allclose(entry["pose"], settled, atol=1e-12)
    background, table, bin_ = doc["objects"]
    assert background["kind"] == "background" and background["mesh"] == "objects/background.glb"
    assert background["physics"]["dynamic"] is False and background["physics"]["collision"] == "mesh"
    assert (table["id"], table["name"], table["mesh"]) == ("obj_000", "object_000", "objects/obj_000.glb")
    assert bin_["name"] == "bin"
    for obj in (table, bin_):
        assert obj["kind"] == "object" and obj["physics"]["dynamic"] is True
        assert obj["physics"]["collision"] == "convex_hull" and obj["physics"]["mass_kg"] > 0
        assert (obj["physics"]["friction"], obj["physics"]["restitution"]) == (0.6, 0.1)
    assert np.asarray(bin_["settle_offset_m"])[2] == pytest.approx(-0.02, abs=1e-3)  # it hovered 2 cm
    assert streamed == doc["objects"]
    assert load_object_glb(scene_json.parent / table["mesh"]).name == "object_000"


def test_reader_ignores_unknown_keys_and_refuses_other_versions(small_scene):
    _, scene_json, _ = small_scene
    doc = json.loads(scene_json.read_text())
    doc["lighting"] = {"future": True}
    doc["objects"][1]["material_class"] = "wood"
    del doc["timings_s"]["uv"]
    scene_json.write_text(json.dumps(doc))
    manifest = read_scene(scene_json.parent)
    assert [o.id for o in manifest.objects] == ["background", "obj_000", "obj_001"]
    assert manifest.timings_s["uv"] == 0.0 and manifest.timings_s["perception"] == 1.5

    scene_json.write_text(json.dumps(dict(doc, version=2)))
    with pytest.raises(Fire3DError, match="version 2") as info:
        read_scene(scene_json)
    assert str(scene_json) in str(info.value)
    scene_json.write_text(json.dumps(dict(doc, format="fire3d-capture")))
    with pytest.raises(Fire3DError, match="not a FIRE3D scene") as info:
        read_scene(scene_json)
    assert str(scene_json) in str(info.value)


def test_failed_export_inside_an_output_folder_leaves_nothing(tmp_path):
    from backend.output import output_folder

    assets = [room_asset(), asset_from_mesh(standing_box([0.3, 0.2, 0.2]), pose(), "obj_000"),
              asset_from_mesh(standing_box([0.3, 0.2, 0.2]), pose(1.0), "obj_001")]

    def interrupt(entry, files):
        if entry["id"] == "obj_000":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), output_folder(tmp_path / "scene", "scene") as tmp:
        write_scene(assets, tmp, engine="geometric", capture_info={"path": "x", "frames": 1},
                    timings={}, job=Job(on_object=interrupt))
    assert list(tmp_path.iterdir()) == []


def test_streamed_objects_are_on_disk_with_their_absolute_paths(tmp_path):
    """Each streamed entry names its GLB's absolute path, complete when the entry arrives."""
    folder = tmp_path / ".scene.partial-x"
    assets = [room_asset(), asset_from_mesh(standing_box([0.3, 0.2, 0.2]), pose(), "obj_000")]
    present = []
    write_scene(assets, folder, engine="geometric", capture_info={"path": "x", "frames": 1}, timings={},
                job=Job(on_object=lambda e, files: present.append(load_object_glb(files["mesh"]).name)))
    assert present == ["background", "object_000"]
    assert read_scene(folder).objects[1].name == "object_000"


def test_mass_is_volume_times_density():
    vertices, faces, _ = box_projected_uvs(standing_box([1.0, 1.0, 1.0]))  # split at seams, as assets are
    config = from_dict(PhysicsConfig, {"density_large_kg_m3": 123.0})
    cube = object_physics(welded_mesh(vertices, faces), np.ones(3), config)
    assert cube.mass_kg == pytest.approx(123.0, rel=1e-6) and cube.density_kg_m3 == 123.0

    cylinder = trimesh.creation.cylinder(radius=0.1, height=0.2, sections=128)
    small = object_physics(welded_mesh(cylinder.vertices, cylinder.faces), np.array([0.2, 0.2, 0.2]), PhysicsConfig())
    assert small.density_kg_m3 == PhysicsConfig().density_small_kg_m3
    assert small.mass_kg == pytest.approx(np.pi * 0.1**2 * 0.2 * small.density_kg_m3, rel=0.01)
    with pytest.raises(Fire3DError, match="unknown option.*density"):
        from_dict(PhysicsConfig, {"density": 5})
