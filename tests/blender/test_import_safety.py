"""Import Scene and a live job against broken scene folders, in real bpy: one clear error, the scene as it was.

Issue 14: a GLB whose nodes form a cycle used to hang Blender; malformed GLBs and a bad obb reached
the user as tracebacks; a KeyError escaping SceneJob.step left the job running for ever with a
half-imported object behind.
"""

import json
import shutil
import struct
import time

import pytest
from conftest import misbehaving_backend
from test_extension import add_user_content, drive_like_the_timer, make_job, user_data_snapshot

bpy = pytest.importorskip("bpy")


def _rewrite_glb(path, edit) -> None:
    blob = path.read_bytes()
    json_length = struct.unpack_from("<I", blob, 12)[0]
    doc = json.loads(blob[20:20 + json_length])
    binary = blob[20 + json_length + 8:]
    edit(doc)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)


def _cycle(doc):
    doc["nodes"].append({"children": [0]})
    doc["nodes"][0]["children"] = [len(doc["nodes"]) - 1]


def _bad_count(doc):
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"] = 10 ** 9


def _bad_component(doc):
    doc["accessors"][0]["componentType"] = 1


BROKEN = {
    "node cycle": ("glb", _cycle, "cycle"),
    "accessor count": ("glb", _bad_count, "run past"),
    "component type": ("glb", _bad_component, "componentType"),
    "bad obb": ("json", lambda o: o.update(obb={"center": [0, 0], "rotation": [], "extents": []}), "obb"),
    "mesh outside": ("json", lambda o: o.update(mesh="../../elsewhere/x.glb"), "outside the scene folder"),
    "missing key": ("json", lambda o: o.pop("physics"), "lacks physics"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_import_scene_refuses_a_broken_folder_with_one_message_and_changes_nothing(bpy_scene, handmade_scene,
                                                                                   tmp_path, case):
    where, edit, expected = BROKEN[case]
    folder = tmp_path / "scene"
    shutil.copytree(handmade_scene, folder)
    data = json.loads((folder / "scene.json").read_text())
    victim = data["objects"][-1]  # the last entry: the ones before it are imported first, then undone
    if where == "glb":
        _rewrite_glb(folder / victim["mesh"], edit)
    else:
        edit(victim)
        (folder / "scene.json").write_text(json.dumps(data))
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    world_before = bpy_scene.rigidbody_world
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=expected) as info:
        bpy.ops.fire3d.import_scene(directory=str(folder))
    assert time.monotonic() - start < 30  # a cycle used to hang for ever
    assert "Traceback" not in str(info.value)
    assert user_data_snapshot() == before
    assert (bpy_scene.rigidbody_world is None) == (world_before is None)


def test_an_event_that_breaks_the_importer_ends_the_job_and_removes_what_it_imported(extension, bpy_scene,
                                                                                     tmp_path, handmade_scene):
    """Two good objects stream in, then an object event without its payload (a KeyError in _handle)."""
    body = f"""
request = json.loads(sys.stdin.readline())
out = request['output']
partial = os.path.join(os.path.dirname(out), '.' + os.path.basename(out) + '.partial-s1')
import shutil
shutil.copytree({str(handmade_scene)!r}, partial)
scene = json.load(open(os.path.join(partial, 'scene.json')))
for entry in scene['objects'][:2]:
    print(json.dumps({{'id': request['id'], 'event': 'object', 'object': entry, 'folder': partial}}), flush=True)
print(json.dumps({{'id': request['id'], 'event': 'object'}}), flush=True)
time.sleep(600)
"""
    backend = misbehaving_backend(tmp_path, "keyerror", body)
    add_user_content(bpy_scene)
    before = user_data_snapshot()
    (tmp_path / "room.mp4").write_bytes(b"")
    job = make_job(extension, bpy_scene, tmp_path / "room.mp4", backend, job_folder=str(tmp_path / "jobs"))
    job.start()
    job.client.cancel_grace_s = 1.0
    drive_like_the_timer(job, limit_s=30)
    assert job.finished and job.error_code == "bad_scene"
    assert "could not be imported" in bpy_scene.fire3d.error and not bpy_scene.fire3d.running
    assert user_data_snapshot() == before
    assert extension.fire3d_blender.jobs.active_job() is None
    assert bpy.ops.fire3d.reconstruct_scene.poll()  # Reconstruct is available again


def test_a_cancelled_job_removes_only_what_it_created(tmp_path):
    """The client's clean-up after a cancel spares a folder that was there before the job, and other jobs' folders."""
    from fire3d_blender import backend_client

    body = (
        "request = json.loads(sys.stdin.readline())\n"
        "print(json.dumps({'id': request['id'], 'event': 'progress', 'stage': 'perception', 'fraction': 0.2}),"
        " flush=True)\n"
        "sys.stdin.readline()\n"
        "print(json.dumps({'id': request['id'], 'event': 'error', 'code': 'cancelled', 'message': 'cancelled'}),"
        " flush=True)\n"
        "time.sleep(600)"
    )
    backend = misbehaving_backend(tmp_path, "cancels", body)
    output = tmp_path / "jobs" / "room"
    output.mkdir(parents=True)  # an empty folder the user made for the result
    theirs = tmp_path / "jobs" / ".myroom.partial-keep"  # another job's temporary folder, not this one's
    theirs.mkdir()
    process = backend_client.BackendProcess(backend)
    job = backend_client.ReconstructionJob(process, tmp_path, output, {}, cancel_grace_s=5.0)
    job.start()
    deadline = time.monotonic() + 30
    while job.stage != "perception":
        assert time.monotonic() < deadline
        job.wait(0.5)
    job.cancel()
    while not job.finished:
        assert time.monotonic() < deadline
        job.wait(0.5)
    process.stop()
    assert output.is_dir() and theirs.is_dir()


def test_an_object_streamed_from_the_jobs_temporary_folder_survives_its_rename(extension, bpy_scene,
                                                                              handmade_scene, tmp_path, monkeypatch):
    """A live job imports each object from the job's temporary folder as it is written; the job may end,
    and the folder be renamed into place, between finding the object's file there and opening it. The
    import then reads it from the finished folder instead of failing (seen once in CI)."""
    importer, glb = extension.fire3d_blender.importer, extension.fire3d_blender.glb
    partial, finished = tmp_path / ".scene.partial-x", tmp_path / "scene"
    shutil.copytree(handmade_scene, partial)
    manifest = importer.read_scene(partial)
    entry = next(e for e in manifest.objects if e.kind == "object")
    read = glb.read_glb

    def renamed_first(path):
        if partial.exists():
            partial.rename(finished)  # the job ends just now
        return read(path)

    monkeypatch.setattr(glb, "read_glb", renamed_first)
    scene_import = importer.SceneImport(bpy_scene, "scene")
    obj = scene_import.add_object(entry, [partial, finished])
    assert obj["fire3d_id"] == entry.id and len(obj.data.vertices) > 0
