"""GLB (binary glTF 2.0) writing and reading for textured object meshes.

Meshes are handed over in the object frame (+Z up, DESIGN.md) and stored +Y up as glTF
requires: an object-frame point (x, y, z) is written as (x, z, −y) and mapped back on
reading. Blender's glTF importer applies the inverse, so an imported GLB lands in the object
frame unchanged. Each mesh carries one PBR material: an sRGB base-colour PNG and a linear
metallic-roughness PNG (G = roughness, B = metallic), both embedded in the binary chunk.
"""

import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from backend.errors import Fire3DError
from backend.geometry import vertex_normals
from backend.job import job_cores

Z_UP_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Rotation taking +Z-up coordinates (x, y, z) to glTF's +Y-up (x, z, −y)."""

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINEAR, _LINEAR_MIPMAP_LINEAR, _CLAMP_TO_EDGE = 9729, 9987, 33071
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "MAT4": 16}
_DTYPES = {_FLOAT: np.float32, _UINT32: np.uint32, 5123: np.uint16, 5121: np.uint8}


@dataclass
class TexturedMesh:
    """One textured triangle mesh in a +Z-up frame (object frame), as stored in a GLB."""

    name: str
    vertices: np.ndarray
    """(V, 3) float32 positions, +Z up."""
    faces: np.ndarray
    """(F, 3) int, counter-clockwise seen from outside."""
    uvs: np.ndarray
    """(V, 2) float32, glTF convention ((0, 0) = top-left texel)."""
    base_color: np.ndarray
    """(T, T, 3) uint8 sRGB."""
    metallic_roughness: np.ndarray
    """(T, T, 3) uint8 linear, G = roughness, B = metallic."""
    normals: np.ndarray | None = None
    """(V, 3) unit normals, +Z up; None: area-weighted from the faces. Meshes whose vertices are
    split along UV seams pass the normals of the closed surface, so shading stays smooth there."""
    observed: np.ndarray | None = None
    """(V,) float32 in [0, 1], stored as the custom attribute ``_OBSERVED``: 1 seen by a camera, 0 completed."""

    def base_color_at(self, face_ids: np.ndarray, barycentric: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 base-colour texels at surface points given as faces and the (u, v) weights of
        their 2nd and 3rd corners (ray-casting hits), nearest texel."""
        f = np.asarray(self.faces)[face_ids]
        w1, w2 = barycentric[:, 0:1], barycentric[:, 1:2]
        uv = self.uvs[f[:, 0]] * (1 - w1 - w2) + self.uvs[f[:, 1]] * w1 + self.uvs[f[:, 2]] * w2
        size = self.base_color.shape[0]
        col = np.clip((uv[:, 0] * size).astype(int), 0, size - 1)
        row = np.clip((uv[:, 1] * size).astype(int), 0, size - 1)
        return self.base_color[row, col]


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _encode_png(image: np.ndarray, what: str) -> bytes:
    """8-bit RGB PNG: every row 'Up'-filtered (minus the row above), deflated at level 1.

    A third of the CPU time of OpenCV's (libpng's) adaptive filtering at the same compression level,
    with files of the same size on baked atlases; zlib releases the GIL, so images encode in parallel.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{what} must be an (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
    height, width = image.shape[:2]
    rows = image.reshape(height, width * 3)
    raw = np.empty((height, width * 3 + 1), np.uint8)
    raw[:, 0] = 2  # filter type Up
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # modulo 256, as the filter defines
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8 bits, RGB, deflate, no interlace
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", zlib.compress(raw.data, 1))
            + _png_chunk(b"IEND", b""))


class PngCache:
    """PNG bytes of texture arrays, encoded once however many GLBs embed them.

    A scene writes each texture twice (its object GLB and scene.glb); ``encode_all`` encodes a
    batch on all cores up front (zlib releases the GIL while it compresses).
    """

    def __init__(self):
        self._by_id: dict[int, tuple[np.ndarray, bytes]] = {}  # keeps the array alive: ids stay unique

    def get(self, image: np.ndarray, what: str) -> bytes:
        hit = self._by_id.get(id(image))
        if hit is None or hit[0] is not image:
            hit = (image, _encode_png(image, what))
            self._by_id[id(image)] = hit
        return hit[1]

    def encode_all(self, images: list[np.ndarray]) -> None:
        from concurrent.futures import ThreadPoolExecutor

        todo = [im for im in images if id(im) not in self._by_id]
        with ThreadPoolExecutor(max_workers=job_cores()) as pool:
            for image, data in zip(todo, pool.map(lambda im: _encode_png(im, "texture"), todo)):
                self._by_id[id(image)] = (image, data)


class _GltfBuilder:
    """Accumulates glTF JSON and one binary buffer (each view 4-byte aligned)."""

    def __init__(self, pngs: PngCache | None = None):
        self.pngs = pngs or PngCache()
        self.doc = {"asset": {"version": "2.0", "generator": "FIRE3D"}, "scene": 0, "scenes": [{"nodes": []}],
                    "nodes": [], "meshes": [], "materials": [], "textures": [], "images": [],
                    # textures are UV atlases: clamp, so mip-maps do not bleed across the atlas border
                    "samplers": [{"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR,
                                  "wrapS": _CLAMP_TO_EDGE, "wrapT": _CLAMP_TO_EDGE}],
                    "accessors": [], "bufferViews": [], "buffers": []}
        self.blob = bytearray()

    def _view(self, data: bytes, target: int | None = None) -> int:
        self.blob += b"\0" * (-len(self.blob) % 4)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.blob += data
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def _accessor(self, array: np.ndarray, component: int, kind: str, target: int, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array, dtype=_DTYPES[component])
        acc = {"bufferView": self._view(array.tobytes(), target), "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:  # required by the spec for POSITION
            acc["min"] = array.min(axis=0).tolist()
            acc["max"] = array.max(axis=0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def _texture(self, image: np.ndarray, what: str) -> int:
        view = self._view(self.pngs.get(image, what))
        self.doc["images"].append({"bufferView": view, "mimeType": "image/png", "name": what})
        self.doc["textures"].append({"sampler": 0, "source": len(self.doc["images"]) - 1})
        return len(self.doc["textures"]) - 1

    def add_mesh(self, mesh: TexturedMesh) -> int:
        """Store ``mesh`` (converted to +Y up) with its material; returns the glTF mesh index."""
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        uvs = np.asarray(mesh.uvs, dtype=np.float32).reshape(-1, 2)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0 or len(faces) == 0:
            raise ValueError(f"mesh {mesh.name!r} needs (V, 3) vertices and (F, 3) faces, both non-empty")
        if len(uvs) != len(vertices):
            raise ValueError(f"mesh {mesh.name!r} has {len(uvs)} uvs for {len(vertices)} vertices")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"mesh {mesh.name!r} has face indices outside its {len(vertices)} vertices")
        normals = vertex_normals(vertices, faces) if mesh.normals is None else np.asarray(mesh.normals, np.float32)
        if normals.shape != vertices.shape:
            raise ValueError(f"mesh {mesh.name!r} has {len(normals)} normals for {len(vertices)} vertices")
        normals = normals @ Z_UP_TO_GLTF.T.astype(np.float32)
        positions = (vertices @ Z_UP_TO_GLTF.T).astype(np.float32)
        attributes = {
            "POSITION": self._accessor(positions, _FLOAT, "VEC3", _ARRAY_BUFFER, bounds=True),
            "NORMAL": self._accessor(normals, _FLOAT, "VEC3", _ARRAY_BUFFER),
            "TEXCOORD_0": self._accessor(uvs, _FLOAT, "VEC2", _ARRAY_BUFFER),
        }
        if mesh.observed is not None:
            observed = np.asarray(mesh.observed, np.float32).reshape(-1, 1)
            if len(observed) != len(vertices):
                raise ValueError(f"mesh {mesh.name!r} has {len(observed)} observed flags for {len(vertices)} vertices")
            attributes["_OBSERVED"] = self._accessor(observed, _FLOAT, "SCALAR", _ARRAY_BUFFER)
        indices = self._accessor(faces.reshape(-1), _UINT32, "SCALAR", _ELEMENT_ARRAY_BUFFER)
        self.doc["materials"].append({
            "name": mesh.name,
            "pbrMetallicRoughness": {
                "baseColorTexture": {"index": self._texture(mesh.base_color, f"{mesh.name}_base_color")},
                "metallicRoughnessTexture": {"index": self._texture(mesh.metallic_roughness,
                                                                    f"{mesh.name}_metallic_roughness")},
                "metallicFactor": 1.0, "roughnessFactor": 1.0},
        })
        self.doc["meshes"].append({"name": mesh.name, "primitives": [{
            "attributes": attributes, "indices": indices, "mode": 4,
            "material": len(self.doc["materials"]) - 1}]})
        return len(self.doc["meshes"]) - 1

    def add_node(self, name: str, mesh_index: int, matrix: np.ndarray | None = None, extras: dict | None = None):
        node = {"name": name, "mesh": mesh_index}
        if matrix is not None:
            node["matrix"] = np.asarray(matrix, dtype=np.float64).T.reshape(-1).tolist()  # column-major
        if extras:
            node["extras"] = extras
        self.doc["nodes"].append(node)
        self.doc["scenes"][0]["nodes"].append(len(self.doc["nodes"]) - 1)

    def write(self, path: str | os.PathLike) -> None:
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        doc = {k: v for k, v in self.doc.items() if v != []}
        text = json.dumps(doc, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 4)
        total = 12 + 8 + len(text) + 8 + len(self.blob)
        with open(path, "wb") as f:
            f.write(struct.pack("<III", _GLB_MAGIC, 2, total))
            f.write(struct.pack("<II", len(text), _CHUNK_JSON) + text)
            f.write(struct.pack("<II", len(self.blob), _CHUNK_BIN) + bytes(self.blob))


def write_mesh_glb(path: str | os.PathLike, mesh: TexturedMesh, extras: dict | None = None,
                   pngs: PngCache | None = None) -> None:
    """One mesh, one node named ``mesh.name``, in the mesh's own (object) frame."""
    builder = _GltfBuilder(pngs)
    builder.add_node(mesh.name, builder.add_mesh(mesh), extras=extras)
    builder.write(path)


def write_assembled_glb(path: str | os.PathLike, meshes: list[TexturedMesh], poses: list[np.ndarray],
                        pngs: PngCache | None = None) -> None:
    """All meshes in one world-space GLB: one node per mesh whose matrix is its pose (object-to-world,
    +Z up) expressed in glTF's +Y-up world, so the mesh data stays in the object frame."""
    to_gltf = np.eye(4)
    to_gltf[:3, :3] = Z_UP_TO_GLTF
    builder = _GltfBuilder(pngs)
    for mesh, pose in zip(meshes, poses, strict=True):
        builder.add_node(mesh.name, builder.add_mesh(mesh), matrix=to_gltf @ np.asarray(pose) @ to_gltf.T)
    builder.write(path)


def _read_accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    width = _COMPONENTS[acc["type"]]
    stride = view.get("byteStride", dtype.itemsize * width)
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    count = acc["count"]
    raw = np.frombuffer(blob, dtype=np.uint8, count=(count - 1) * stride + dtype.itemsize * width, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, dtype.itemsize * width), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def _read_texture(doc: dict, blob: bytes, texture_info: dict | None, path: Path) -> np.ndarray:
    if texture_info is None:
        raise Fire3DError(f"{path} has a material without the texture FIRE3D expects: re-export the scene.")
    image = doc["images"][doc["textures"][texture_info["index"]]["source"]]
    view = doc["bufferViews"][image["bufferView"]]
    start = view.get("byteOffset", 0)
    data = np.frombuffer(blob, dtype=np.uint8, count=view["byteLength"], offset=start)
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if decoded is None:
        raise Fire3DError(f"{path} holds a texture that cannot be decoded: re-export the scene.")
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


def _read_normals(doc: dict, blob: bytes, attributes: dict) -> np.ndarray | None:
    if "NORMAL" not in attributes:
        return None
    return (_read_accessor(doc, blob, attributes["NORMAL"]).astype(np.float64) @ Z_UP_TO_GLTF).astype(np.float32)


def read_glb(path: str | os.PathLike) -> list[TexturedMesh]:
    """The meshes of a GLB written by this module, back in the +Z-up frame (node transforms ignored)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise Fire3DError(f"{path} cannot be read ({exc.strerror}): check the scene folder.") from exc
    if len(data) < 20 or struct.unpack_from("<I", data)[0] != _GLB_MAGIC:
        raise Fire3DError(f"{path} is not a GLB file: re-export the scene.")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2 or total != len(data):
        raise Fire3DError(f"{path} is truncated or not glTF 2.0 (header says {total} bytes, file has "
                          f"{len(data)}): re-export the scene.")
    doc, blob, offset = None, b"", 12
    while offset + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + length]
        if kind == _CHUNK_JSON:
            doc = json.loads(chunk)
        elif kind == _CHUNK_BIN:
            blob = chunk
        offset += 8 + length
    if doc is None:
        raise Fire3DError(f"{path} has no JSON chunk: re-export the scene.")
    meshes = []
    for node in doc.get("nodes", []):
        if "mesh" not in node:
            continue
        primitive = doc["meshes"][node["mesh"]]["primitives"][0]
        attributes = primitive["attributes"]
        if "material" not in primitive or "TEXCOORD_0" not in attributes or "indices" not in primitive:
            raise Fire3DError(f"{path} has a mesh without the indices, UVs or material FIRE3D writes: "
                              "re-export the scene with FIRE3D.")
        material = doc["materials"][primitive["material"]].get("pbrMetallicRoughness", {})
        positions = _read_accessor(doc, blob, attributes["POSITION"]).astype(np.float64)
        meshes.append(TexturedMesh(
            name=node.get("name", ""),
            vertices=(positions @ Z_UP_TO_GLTF).astype(np.float32),
            faces=_read_accessor(doc, blob, primitive["indices"]).reshape(-1, 3).astype(np.int64),
            uvs=_read_accessor(doc, blob, attributes["TEXCOORD_0"]).astype(np.float32),
            base_color=_read_texture(doc, blob, material.get("baseColorTexture"), path),
            metallic_roughness=_read_texture(doc, blob, material.get("metallicRoughnessTexture"), path),
            normals=_read_normals(doc, blob, attributes),
            observed=(_read_accessor(doc, blob, attributes["_OBSERVED"]).reshape(-1).astype(np.float32)
                      if "_OBSERVED" in attributes else None),
        ))
    if not meshes:
        raise Fire3DError(f"{path} contains no mesh: re-export the scene.")
    return meshes
