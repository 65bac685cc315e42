"""The Blender side's bpy-free scene readers (fire3d_blender.glb, .scene_format) against hostile folders.

Every case of issue 14 that reaches these readers gets its own regression test, and hypothesis
mutates real GLB and scene.json files (truncation, byte flips, wrong types, huge and negative
numbers, nesting, hostile paths): each input either reads or raises SceneFormatError (GLBError is
one), never anything else, and never hangs.
"""

import copy
import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fire3d_blender import glb
from fire3d_blender.scene_format import MAX_OBJECTS, SceneFormatError, read_scene

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def box_glb(extents=(0.4, 0.3, 0.2)) -> bytes:
    """A real GLB (trimesh's exporter) holding one box with normals and UVs."""
    box = trimesh.creation.box(extents=extents)
    box.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((len(box.vertices), 2)))
    return box.export(file_type="glb")


def split_glb(blob: bytes) -> tuple[dict, bytes]:
    json_length = struct.unpack_from("<I", blob, 12)[0]
    doc = json.loads(blob[20:20 + json_length])
    binary = blob[20 + json_length + 8:]
    return doc, binary


def join_glb(doc: dict, binary: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def entry(obj_id: str, kind: str, mesh: str, **extra) -> dict:
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.0] if kind == "object" else [0, 0, 0]
    return {"id": obj_id, "kind": kind, "name": obj_id, "mesh": mesh, "pose": pose.tolist(),
            "obb": {"center": [0.5, 0, 0.1], "rotation": np.eye(3).tolist(), "extents": [0.4, 0.3, 0.2]},
            "confidence": 0.9,
            "physics": {"dynamic": kind == "object", "mass_kg": 2.0, "friction": 0.6, "restitution": 0.1,
                        "collision": "convex_hull" if kind == "object" else "mesh"}, **extra}


def scene_json(objects: list[dict]) -> dict:
    return {"format": "fire3d-scene", "version": 1, "units": "meters", "up": "+Z", "engine": "geometric",
            "capture": {"path": "room.mp4"}, "timings_s": {"total": 1.0}, "objects": objects}


@pytest.fixture
def scene(tmp_path) -> Path:
    """A valid scene folder: one object and the background, real GLBs."""
    folder = tmp_path / "scene"
    (folder / "objects").mkdir(parents=True)
    (folder / "objects/obj_000.glb").write_bytes(box_glb())
    (folder / "objects/background.glb").write_bytes(box_glb((4, 4, 0.1)))
    data = scene_json([entry("obj_000", "object", "objects/obj_000.glb"),
                       entry("background", "background", "objects/background.glb")])
    (folder / "scene.json").write_text(json.dumps(data))
    return folder


def write_glb(tmp_path: Path, edit) -> Path:
    doc, binary = split_glb(box_glb())
    edited = edit(doc, binary)
    binary = edited if isinstance(edited, bytes) else binary
    path = tmp_path / "edited.glb"
    path.write_bytes(join_glb(doc, binary))
    return path


def test_a_valid_scene_and_its_glbs_read(scene):
    manifest = read_scene(scene)
    assert [obj.id for obj in manifest.objects] == ["obj_000", "background"]
    mesh = glb.read_glb(scene / "objects/obj_000.glb")
    extent = mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)
    assert np.allclose(extent, [0.4, 0.2, 0.3], atol=1e-5)  # glTF +Y up on disk: trimesh wrote y as "up"
    assert len(mesh.triangles) == 12 and mesh.uvs is not None


def test_a_glb_whose_nodes_form_a_cycle_is_refused_at_once(tmp_path):
    def cycle(doc, binary):
        doc["nodes"] = [{"mesh": 0, "children": [1]}, {"children": [0]}]
        doc["scenes"] = [{"nodes": [0]}]

    with pytest.raises(glb.GLBError, match="cycle"):
        glb.read_glb(write_glb(tmp_path, cycle))

    def cycle_without_scene(doc, binary):
        doc["nodes"] = [{"mesh": 0, "children": [1]}, {"children": [0]}]
        del doc["scenes"], doc["scene"]

    with pytest.raises(glb.GLBError, match="cycle"):
        glb.read_glb(write_glb(tmp_path, cycle_without_scene))


def _set(path: str, value):
    def edit(doc, binary):
        *keys, last = path.split(".")
        target = doc
        for key in keys:
            target = target[int(key)] if key.isdigit() else target[key]
        if value is KeyError:
            del target[int(last) if last.isdigit() else last]
        else:
            target[int(last) if last.isdigit() else last] = value
    return edit


def _position(doc) -> int:
    return doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]


BAD_GLB_EDITS = {
    "accessor count past the buffer": (lambda d, b: d["accessors"][_position(d)].update(count=10 ** 9), "run past"),
    "negative accessor count": (lambda d, b: d["accessors"][_position(d)].update(count=-3), "count"),
    "accessor offset past the view": (lambda d, b: d["accessors"][_position(d)].update(byteOffset=1 << 20),
                                      "run past"),
    "stride smaller than an element": (lambda d, b: d["bufferViews"][d["accessors"][_position(d)]["bufferView"]]
                                       .update(byteStride=4), "byteStride"),
    "unknown componentType": (lambda d, b: d["accessors"][_position(d)].update(componentType=5130),
                              "componentType"),
    "float indices": (lambda d, b: d["accessors"][d["meshes"][0]["primitives"][0]["indices"]]
                      .update(componentType=5126), "componentType"),
    "buffer view past the binary chunk": (lambda d, b: d["bufferViews"][0].update(byteLength=1 << 30), "spans"),
    "mesh index out of range": (_set("nodes.0.mesh", 7), "meshes"),
    "accessor index out of range": (lambda d, b: d["meshes"][0]["primitives"][0]["attributes"]
                                    .update(POSITION=99), "accessors"),
    "string index": (lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].update(POSITION="0"), "index"),
    "missing POSITION": (lambda d, b: d["meshes"][0]["primitives"][0]["attributes"].pop("POSITION"), "POSITION"),
    "missing count": (lambda d, b: d["accessors"][_position(d)].pop("count"), "count"),
    "missing primitives": (lambda d, b: d["meshes"][0].pop("primitives"), "primitives"),
    "node matrix of the wrong size": (_set("nodes.0.matrix", [1, 0, 0]), "matrix"),
    "NaN translation": (_set("nodes.0.translation", [0, float("nan"), 0]), "translation"),
    "_OBSERVED of the wrong type": (lambda d, b: d["meshes"][0]["primitives"][0]["attributes"]
                                    .update(_OBSERVED=_position(d)), r"_OBSERVED\) has type"),
    "material out of range": (lambda d, b: d["meshes"][0]["primitives"][0].update(material=5), "materials"),
}


@pytest.mark.parametrize("case", sorted(BAD_GLB_EDITS))
def test_a_malformed_glb_is_one_glb_error_naming_the_file(tmp_path, case):
    edit, expected = BAD_GLB_EDITS[case]
    path = write_glb(tmp_path, edit)
    with pytest.raises(glb.GLBError, match=expected) as info:
        glb.read_glb(path)
    assert str(path) in str(info.value)


def test_vertex_indices_out_of_range_are_refused(tmp_path):
    def far_index(doc, binary):
        acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
        view = doc["bufferViews"][acc["bufferView"]]
        dtype = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[acc["componentType"]]
        data = bytearray(binary)
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        data[start:start + np.dtype(dtype).itemsize] = np.array([200], dtype=dtype).tobytes()
        return bytes(data)

    with pytest.raises(glb.GLBError, match="refers to vertex 200"):
        glb.read_glb(write_glb(tmp_path, far_index))


def test_a_chunk_length_past_the_end_of_the_file_is_refused(tmp_path):
    blob = bytearray(box_glb())
    struct.pack_into("<I", blob, 12, len(blob) * 2)
    path = tmp_path / "chunk.glb"
    path.write_bytes(bytes(blob))
    with pytest.raises(glb.GLBError, match="runs past the end"):
        glb.read_glb(path)


def test_a_deeply_nested_glb_json_chunk_is_refused_before_parsing(tmp_path):
    text = b"[" * 200_000 + b"]" * 200_000
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    path = tmp_path / "deep.glb"
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
    with pytest.raises(glb.GLBError, match="nested"):
        glb.read_glb(path)


def _edit_scene(scene: Path, edit) -> None:
    data = json.loads((scene / "scene.json").read_text())
    edit(data)
    (scene / "scene.json").write_text(json.dumps(data))


@pytest.mark.parametrize("mesh", ["../../elsewhere/x.glb", "objects/../../x.glb", "/etc/passwd", "C:\\x.glb", ""])
def test_mesh_paths_outside_the_scene_folder_are_refused(scene, mesh, tmp_path):
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere/x.glb").write_bytes(box_glb())
    _edit_scene(scene, lambda d: d["objects"][0].update(mesh=mesh))
    with pytest.raises(SceneFormatError, match="outside the scene folder|relative to the scene folder"):
        read_scene(scene)


def test_collision_parts_outside_the_scene_folder_are_refused(scene):
    _edit_scene(scene, lambda d: d["objects"][0]["physics"].update(collision="convex_decomposition",
                                                                   collision_parts=["../x.glb"]))
    with pytest.raises(SceneFormatError, match="outside the scene folder"):
        read_scene(scene)


def test_a_symlink_out_of_the_scene_folder_is_refused(scene, tmp_path):
    outside = tmp_path / "secret.glb"
    outside.write_bytes(box_glb())
    (scene / "objects/obj_000.glb").unlink()
    (scene / "objects/obj_000.glb").symlink_to(outside)
    with pytest.raises(SceneFormatError, match="symbolic link"):
        read_scene(scene)


def test_a_symlink_loop_is_refused(scene):
    (scene / "objects/obj_000.glb").unlink()
    os.symlink("loop_b.glb", scene / "objects/obj_000.glb")
    os.symlink("obj_000.glb", scene / "objects/loop_b.glb")
    with pytest.raises(SceneFormatError):
        read_scene(scene)


BAD_OBBS = [None, [1, 2, 3], {"center": [0, 0]}, {"center": [0, 0, 0], "rotation": [[1, 0, 0]], "extents": [1, 1, 1]},
            {"center": [0, 0, 0], "rotation": (np.eye(3) * 2).tolist(), "extents": [1, 1, 1]},
            {"center": [0, 0, "x"], "rotation": np.eye(3).tolist(), "extents": [1, 1, 1]},
            {"center": [0, 0, 0], "rotation": np.eye(3).tolist(), "extents": [1, -1, 1]}]


@pytest.mark.parametrize("obb", BAD_OBBS[1:], ids=range(1, len(BAD_OBBS)))
def test_a_bad_obb_is_refused(scene, obb):
    _edit_scene(scene, lambda d: d["objects"][0].update(obb=obb))
    with pytest.raises(SceneFormatError, match="obb"):
        read_scene(scene)


@pytest.mark.parametrize("key", ["id", "kind", "mesh", "pose", "physics"])
def test_a_missing_key_is_refused(scene, key):
    _edit_scene(scene, lambda d: d["objects"][0].pop(key))
    with pytest.raises(SceneFormatError, match=f"lacks {key}"):
        read_scene(scene)


def test_a_deeply_nested_scene_json_is_refused_before_parsing(scene):
    (scene / "scene.json").write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(SceneFormatError, match="nested"):
        read_scene(scene)


def test_more_objects_than_the_cap_are_refused_with_the_cap_named(scene):
    _edit_scene(scene, lambda d: d.update(objects=[d["objects"][1]] * (MAX_OBJECTS + 1)))
    with pytest.raises(SceneFormatError, match=f"at most {MAX_OBJECTS}"):
        read_scene(scene)


# --- property tests ---------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2 ** 70), 2 ** 70) | st.floats(allow_nan=True)
    | st.text(max_size=12) | st.sampled_from(["../x.glb", "/etc/passwd", "objects/obj_000.glb", "\0"]),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=20,
)


def _paths(value, prefix=()):
    """Every (path, value) inside a JSON document."""
    yield prefix, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield from _paths(child, (*prefix, key))


def _replace(doc, path, value):
    doc = copy.deepcopy(doc)
    if not path:
        return value
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return doc


def _reads_or_refuses(read, path):
    try:
        read(path)
    except SceneFormatError as exc:
        assert str(exc)


BOX_DOC, BOX_BINARY = split_glb(box_glb())
BOX_PATHS = list(_paths(BOX_DOC))


@FAST
@given(cut=st.integers(0, len(box_glb())), flips=st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(1, 255)),
                                                         max_size=6))
def test_truncated_or_flipped_glbs_read_or_give_a_glb_error(tmp_path, cut, flips):
    blob = bytearray(box_glb()[:cut] if cut % 2 else box_glb())
    for where, mask in flips:
        if blob:
            blob[where % len(blob)] ^= mask
    path = tmp_path / "fuzz.glb"
    path.write_bytes(bytes(blob))
    _reads_or_refuses(glb.read_glb, path)


@FAST
@given(choice=st.integers(0, len(BOX_PATHS) - 1), value=JSON_VALUES)
def test_glbs_with_a_value_replaced_read_or_give_a_glb_error(tmp_path, choice, value):
    doc = _replace(BOX_DOC, BOX_PATHS[choice][0], value)
    path = tmp_path / "fuzz.glb"
    text = json.dumps(doc, allow_nan=True).encode()
    text += b" " * (-len(text) % 4)
    chunks = (struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(BOX_BINARY), 0x004E4942)
              + BOX_BINARY)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
    _reads_or_refuses(glb.read_glb, path)


SCENE_DOC = {**scene_json([entry("obj_000", "object", "objects/obj_000.glb"),
                           entry("background", "background", "objects/background.glb")]),
             "cameras": {"width": 64, "height": 48, "K": [[50, 0, 32], [0, 50, 24], [0, 0, 1]],
                         "frames": [{"source": "clip.mp4#0", "T_world_cam": np.eye(4).tolist()}]}}
SCENE_PATHS = list(_paths(SCENE_DOC))


@FAST
@given(choice=st.integers(0, len(SCENE_PATHS) - 1), value=JSON_VALUES)
def test_scene_json_with_a_value_replaced_reads_or_gives_a_scene_error(scene, choice, value):
    doc = _replace(SCENE_DOC, SCENE_PATHS[choice][0], value)
    (scene / "scene.json").write_text(json.dumps(doc, allow_nan=True))
    _reads_or_refuses(read_scene, scene)


@FAST
@given(cut=st.integers(0, len(json.dumps(SCENE_DOC))))
def test_truncated_scene_json_gives_a_scene_error(scene, cut):
    text = json.dumps(SCENE_DOC)
    (scene / "scene.json").write_text(text[:cut])
    if cut < len(text):
        with pytest.raises(SceneFormatError):
            read_scene(scene)
