"""The extension inside real bpy 5.0.1: registration, import, physics, failures, cancel, modal path."""

import json
import shutil
import time

import numpy as np
import pytest
from conftest import ALIAS, misbehaving_backend, reference_world_vertices, run_backend_helper

bpy = pytest.importorskip("bpy")

SHAPES = {"convex_hull": "CONVEX_HULL", "mesh": "MESH", "convex_decomposition": "COMPOUND", "box": "COMPOUND"}


def world_vertices(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    matrix = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]


def user_data_snapshot() -> dict:
    return {kind: sorted(block.name for block in getattr(bpy.data, kind))
            for kind in ("objects", "collections", "meshes", "materials", "images")}


def add_user_content(scene):
    """What an artist already had: a chair object named like an imported one, in a collection."""
    mesh = bpy.data.meshes.new("my chair")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    chair = bpy.data.objects.new("object_000", mesh)
    props = bpy.data.collections.new("Props")
    scene.collection.children.link(props)
    props.objects.link(chair)
    return chair


def imported_collections(scene):
    return [c for c in scene.collection.children if c.name.startswith("FIRE3D ")]


def test_register_unregister_register_leaves_no_trace(extension):
    import addon_utils

    def fail(exc):
        raise exc

    for _ in range(2):
        addon_utils.disable(ALIAS, default_set=True, handle_error=fail)
        assert not hasattr(bpy.types.Scene, "fire3d")
        assert not hasattr(bpy.types, "FIRE3D_PT_reconstruct")
        assert not hasattr(bpy.types, "FIRE3D_OT_reconstruct_scene")
        assert ALIAS not in bpy.context.preferences.addons
        addon_utils.enable(ALIAS, default_set=True, handle_error=fail)
        assert hasattr(bpy.types.Scene, "fire3d")
        assert hasattr(bpy.types, "FIRE3D_PT_reconstruct")
        assert bpy.ops.fire3d.import_scene.idname() == "FIRE3D_OT_import_scene"
        assert bpy.context.preferences.addons[ALIAS].preferences.engine == "auto"


def check_imported_scene(scene, folder, scene_import=None):
    """Objects match scene.json one to one, with geometry, materials and rigid bodies as specified."""
    data = json.loads((folder / "scene.json").read_text())
    reference = reference_world_vertices(folder)
    (collection,) = imported_collections(scene)
    children = {c.name.split(".")[0]: c for c in collection.children}
    assert set(children) == {"Objects", "Background"}
    imported = {obj["fire3d_id"]: obj for obj in collection.all_objects if "fire3d_id" in obj}
    assert sorted(imported) == sorted(entry["id"] for entry in data["objects"])
    for entry in data["objects"]:
        obj = imported[entry["id"]]
        assert obj.name == entry["name"]
        expected_collection = children["Background" if entry["kind"] == "background" else "Objects"]
        assert obj.name in expected_collection.objects
        np.testing.assert_allclose(np.array(obj.matrix_world), entry["pose"], atol=1e-6)
        np.testing.assert_allclose(world_vertices(obj), reference[entry["id"]], atol=1e-3)
        assert obj["fire3d_confidence"] == pytest.approx(entry["confidence"])
        np.testing.assert_allclose(list(obj["fire3d_obb_extents"]), entry["obb"]["extents"], atol=1e-9)

        bsdf = obj.active_material.node_tree.nodes["Principled BSDF"]
        (base_link,) = bsdf.inputs["Base Color"].links
        assert base_link.from_node.type == "TEX_IMAGE"
        image = base_link.from_node.image
        assert image.colorspace_settings.name == "sRGB" and image.packed_file is not None
        assert image.size[0] > 8  # the real texture, decoded from the packed PNG
        roughness = bsdf.inputs["Roughness"].links[0].from_socket
        metallic = bsdf.inputs["Metallic"].links[0].from_socket
        assert (roughness.node.type, roughness.name, metallic.name) == ("SEPARATE_COLOR", "Green", "Blue")
        mr_image = roughness.node.inputs["Color"].links[0].from_node.image
        assert mr_image.colorspace_settings.name == "Non-Color"

        body, physics = obj.rigid_body, entry["physics"]
        if entry["kind"] == "background":
            assert (body.type, body.collision_shape) == ("PASSIVE", "MESH")
            continue
        assert body.type == "ACTIVE" and body.enabled
        assert body.mass == pytest.approx(physics["mass_kg"], rel=1e-5)
        assert body.friction == pytest.approx(physics["friction"], rel=1e-5)
        assert body.restitution == pytest.approx(physics["restitution"], rel=1e-5)
        assert body.collision_shape == SHAPES[physics["collision"]]
        if physics["collision"] == "convex_decomposition":
            assert sorted(child.rigid_body.collision_shape for child in obj.children) == ["CONVEX_HULL"] * len(
                physics["collision_parts"])
        if physics["collision"] == "box":
            (box,) = obj.children
            assert box.rigid_body.collision_shape == "BOX"
            np.testing.assert_allclose(box.dimensions, obj.dimensions, atol=1e-5)
    assert scene.rigidbody_world is not None
    return imported


def test_import_scene_operator_builds_the_scene_as_specified(bpy_scene, handmade_scene):
    assert bpy.ops.fire3d.import_scene(directory=str(handmade_scene)) == {"FINISHED"}
    check_imported_scene(bpy_scene, handmade_scene)
    assert imported_collections(bpy_scene)[0].name == "FIRE3D test_room"
    assert bpy_scene.fire3d.last_objects == 6


def test_import_of_the_real_exporters_scene(bpy_scene, exported_scene):
    assert bpy.ops.fire3d.import_scene(directory=str(exported_scene)) == {"FINISHED"}
    check_imported_scene(bpy_scene, exported_scene)


def test_the_captures_camera_comes_back_animated_over_its_frames(extension, bpy_scene, exported_scene):
    """scene.json's camera path becomes a keyframed camera: the video's frame k shows frame k's pose,
    looking the way the OpenCV camera looked, with the lens of its intrinsics; discard removes it."""
    from fire3d_blender import importer

    cameras = json.loads((exported_scene / "scene.json").read_text())["cameras"]
    scene_import, _ = importer.import_scene_folder(bpy_scene, exported_scene)
    camera = bpy_scene.camera
    assert camera is not None and camera.name.endswith("camera") and camera.type == "CAMERA"
    assert camera.data.lens == pytest.approx(250.0 / 320 * 36.0)
    for i, frame in enumerate(cameras["frames"]):
        bpy_scene.frame_set(1 + 10 * i)  # "exported_room.mp4#10i" is Blender frame 10i + 1
        T = np.array(frame["T_world_cam"])
        world = np.array(camera.matrix_world)
        np.testing.assert_allclose(world[:3, 3], T[:3, 3], atol=1e-4)
        np.testing.assert_allclose(-world[:3, 2], T[:3, 2], atol=1e-4)  # Blender looks down -Z, OpenCV along +z
        np.testing.assert_allclose(world[:3, 1], -T[:3, 1], atol=1e-4)  # Blender's up is OpenCV's -y
    scene_import.discard()
    assert bpy_scene.camera is None and not bpy.data.cameras and not bpy.data.actions


def test_importing_twice_gives_two_collections_and_keeps_user_data(bpy_scene, handmade_scene):
    chair = add_user_content(bpy_scene)
    before = user_data_snapshot()
    bpy.ops.fire3d.import_scene(directory=str(handmade_scene))
    bpy.ops.fire3d.import_scene(directory=str(handmade_scene))
    first, second = imported_collections(bpy_scene)
    assert first.name == "FIRE3D test_room" and second.name.startswith("FIRE3D test_room.")
    assert len(first.all_objects) == len(second.all_objects)
    assert chair.name == "object_000" and chair.data.name == "my chair" and "Props" in bpy.data.collections
    after = user_data_snapshot()
    for kind, names in before.items():
        assert set(names) <= set(after[kind])


@pytest.mark.parametrize("scene_fixture", ["handmade_scene", "exported_scene"])
def test_imported_scene_rests_under_simulation(extension, bpy_scene, request, scene_fixture):
    folder = request.getfixturevalue(scene_fixture)
    bpy.ops.fire3d.import_scene(directory=str(folder))
    objects = [o for o in imported_collections(bpy_scene)[0].all_objects if o.get("fire3d_kind") == "object"]
    floor = next(o for o in bpy.data.objects if o.get("fire3d_kind") == "background")
    floor_top = world_vertices(floor)[:, 2].max()
    cache = bpy_scene.rigidbody_world.point_cache
    cache_range, frame = (cache.frame_start, cache.frame_end), bpy_scene.frame_current
    moved = extension.fire3d_blender.physics.rest_check(bpy_scene, objects, frames=120)
    assert np.mean(np.array(list(moved.values())) < 0.02) >= 0.9, moved
    # the check leaves the scene as it found it, every object where the import put it: on the floor, not in it
    assert (cache.frame_start, cache.frame_end) == cache_range and bpy_scene.frame_current == frame
    lowest = np.array([world_vertices(o)[:, 2].min() for o in objects])
    assert lowest.min() > floor_top - 0.01


@pytest.mark.parametrize("hulls_only", [False, True])
def test_a_stool_tucked_under_a_desk_stays_put_through_the_desks_convex_pieces(extension, bpy_scene, tmp_path,
                                                                                hulls_only):
    folder = tmp_path / "tucked"
    result = run_backend_helper("make-tucked-scene", str(folder), *(["--hulls-only"] if hulls_only else []))
    assert result.returncode == 0, result.stderr
    desk = next(e for e in json.loads((folder / "scene.json").read_text())["objects"] if e["id"] == "obj_000")
    assert desk["physics"]["collision"] == ("convex_hull" if hulls_only else "convex_decomposition")
    bpy.ops.fire3d.import_scene(directory=str(folder))
    objects = [o for o in imported_collections(bpy_scene)[0].all_objects if o.get("fire3d_kind") == "object"]
    moved = extension.fire3d_blender.physics.rest_check(bpy_scene, objects, frames=60)
    assert max(moved.values()) < 0.02, moved
    # the desk's hull fills the stool's space: without pieces the export can only glue the stool to it
    constraints = bpy_scene.rigidbody_world.constraints
    assert len(constraints.objects if constraints else []) == (1 if hulls_only else 0)


# --- live jobs: the modal operator's timer calls SceneJob.step; background mode blocks on it ---


def drive_like_the_timer(job, limit_s=60.0, on_step=None):
    """What FIRE3D_OT_reconstruct_scene.modal does on each TIMER event."""
    deadline = time.monotonic() + limit_s
    while not job.step():
        assert time.monotonic() < deadline, "job did not end"
        if on_step is not None:
            on_step(job)
        time.sleep(0.05)


def make_job(extension, scene, clip, backend_python, **overrides):
    settings = extension.fire3d_blender.preferences.settings(bpy.context)
    settings.backend_python = str(backend_python)
    for key, value in overrides.items():
        setattr(settings, key, value)
    return extension.fire3d_blender.jobs.SceneJob(scene, str(clip), settings)


FAILURES = {
    "crash": ('sys.stdin.readline()\nprint("model file is corrupt: /ckpt/model.safetensors", file=sys.stderr)\n'
              "sys.exit(1)", "model file is corrupt", "backend_crashed"),
    "hang": ('print("warming up the GPU", file=sys.stderr, flush=True)\ntime.sleep(600)', "warming up the GPU",
             "backend_hung"),
    "error": ("request = json.loads(sys.stdin.readline())\nprint(json.dumps({'id': request['id'], 'event': 'error', "
              "'code': 'bad_input', 'message': 'depth/000012.png is missing'}), flush=True)\ntime.sleep(600)",
              "depth/000012.png is missing", "bad_input"),
}


@pytest.mark.parametrize("failure", sorted(FAILURES))
def test_failing_backend_leaves_the_scene_unchanged_and_shows_its_message(extension, bpy_scene, tmp_path, failure):
    body, message, code = FAILURES[failure]
    backend = misbehaving_backend(tmp_path, failure, body)
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    job = make_job(extension, bpy_scene, tmp_path, backend, hang_timeout_s=1.5, job_folder=str(tmp_path / "jobs"))
    job.start()
    assert bpy_scene.fire3d.running
    drive_like_the_timer(job)
    assert job.error_code == code and message in job.error
    assert message in bpy_scene.fire3d.error and not bpy_scene.fire3d.running
    assert user_data_snapshot() == before
    assert not job.output.exists()


def test_operator_in_background_mode_reports_the_backends_message(extension, bpy_scene, tmp_path):
    backend = misbehaving_backend(tmp_path, "crash", FAILURES["crash"][0])
    prefs = bpy.context.preferences.addons[ALIAS].preferences
    prefs.backend_python, prefs.job_folder = str(backend), str(tmp_path / "jobs")
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    try:
        with pytest.raises(RuntimeError, match="model file is corrupt"):
            bpy.ops.fire3d.reconstruct_scene(clip=str(tmp_path))
    finally:
        prefs.backend_python, prefs.job_folder = "", ""
    assert user_data_snapshot() == before
    assert "model file is corrupt" in bpy_scene.fire3d.error


def streaming_backend(tmp_path, scene_folder, n_objects):
    """A backend stand-in that streams ``n_objects`` of a real scene folder, then ignores cancel."""
    body = f"""
request = json.loads(sys.stdin.readline())
out = request['output']
partial = os.path.join(os.path.dirname(out), '.' + os.path.basename(out) + '.partial-s1')
import shutil
shutil.copytree({str(scene_folder)!r}, partial)
print(json.dumps({{'id': request['id'], 'event': 'started', 'partial': partial}}), flush=True)
scene = json.load(open(os.path.join(partial, 'scene.json')))
for entry in scene['objects'][:{n_objects}]:
    files = {{'mesh': os.path.join(partial, entry['mesh'])}}
    print(json.dumps({{'id': request['id'], 'event': 'object', 'object': entry, 'files': files}}), flush=True)
time.sleep(600)
"""
    return misbehaving_backend(tmp_path, "streaming", body)


def test_cancelled_job_removes_what_streamed_in_and_leaves_no_job_folder(extension, bpy_scene, tmp_path,
                                                                       handmade_scene):
    backend = streaming_backend(tmp_path, handmade_scene, 3)
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    job = make_job(extension, bpy_scene, tmp_path / "room.mp4", backend, job_folder=str(tmp_path / "jobs"))
    (tmp_path / "room.mp4").write_bytes(b"")
    job.start()
    job.client.cancel_grace_s = 1.0
    deadline = time.monotonic() + 30
    while job.scene_import is None or len(job.scene_import.objects) < 3:  # the room fills up as objects stream in
        assert time.monotonic() < deadline
        job.step(timeout_s=0.2)
    seen = [obj.name for obj in job.scene_import.objects.values()]
    assert len(imported_collections(bpy_scene)) == 1 and len(seen) == 3
    job.cancel()
    drive_like_the_timer(job, limit_s=30)
    assert job.error_code == "cancelled" and bpy_scene.fire3d.error == ""
    assert user_data_snapshot() == before
    assert not job.output.exists() and not list((tmp_path / "jobs").iterdir())


@pytest.mark.slow
def test_real_backend_cancel_mid_job_leaves_nothing(extension, bpy_scene, tmp_path, synth_capture):
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    backend_python = extension.fire3d_blender.backend_client.default_backend_python()
    job = make_job(extension, bpy_scene, synth_capture, backend_python, job_folder=str(tmp_path / "jobs"))
    job.start()

    def cancel_once_running(job):
        if job.client.stage and not job.client.cancelling:
            job.cancel()

    drive_like_the_timer(job, limit_s=120, on_step=cancel_once_running)
    assert job.error_code == "cancelled"
    assert user_data_snapshot() == before
    assert not job.output.exists()
    shutil.rmtree(tmp_path / "jobs", ignore_errors=True)


def test_preferences_take_the_backends_defaults_and_send_only_what_changed(extension):
    """One default per setting: the preferences read theirs from the backend's schema, and a request
    carries only the settings the user changed."""
    from fire3d_blender import config_schema

    prefs = bpy.context.preferences.addons[extension.__name__].preferences
    prefs_class = type(prefs)
    for prop, path in (("engine", "engine"), ("device", "device"), ("texture_size", "meshing.texture_size"),
                       ("max_faces", "meshing.max_faces")):
        definition = prefs_class.bl_rna.properties[prop]
        assert str(definition.default) == str(config_schema.default(path)), prop
        if definition.type == "ENUM":
            assert [item.identifier for item in definition.enum_items] == [str(c) for c in
                                                                          config_schema.choices(path)], prop
    settings = extension.fire3d_blender.preferences.Settings(None)
    assert settings.backend_options() == {}
    settings.max_faces, settings.engine = 20000, "geometric"
    assert settings.backend_options() == {"engine": "geometric", "meshing": {"max_faces": 20000}}
