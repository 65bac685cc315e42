"""A small bpy-free reader for the GLB files of a scene folder (glTF 2.0 binary).

Reads triangle primitives of every node (node transforms applied), their PBR material
factors and textures (image bytes, left encoded for Blender to decode lazily), and maps
glTF's +Y-up axes back to the object frame: glTF (x, y, z) → object (x, −z, y) (DESIGN.md).
"""

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_TRIANGLES = 4
# glTF (x, y, z) -> object frame (x, -z, y)
GLTF_TO_OBJECT = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


class GLBError(ValueError):
    """A GLB that cannot be read; the message names the file."""


@dataclass
class Texture:
    data: bytes
    """Encoded image (PNG or JPEG) exactly as stored in the GLB."""
    mime_type: str
    name: str


@dataclass
class Material:
    name: str
    base_color_factor: tuple = (1.0, 1.0, 1.0, 1.0)
    metallic_factor: float = 1.0
    roughness_factor: float = 1.0
    base_color_texture: Texture | None = None
    metallic_roughness_texture: Texture | None = None
    """glTF layout: G = roughness, B = metallic, linear."""


@dataclass
class MeshData:
    """Triangles in the object frame; ``uvs`` in glTF convention (v down), per vertex."""

    vertices: np.ndarray
    """(V, 3) float32"""
    triangles: np.ndarray
    """(F, 3) int32"""
    uvs: np.ndarray | None
    """(V, 2) float32 or None"""
    normals: np.ndarray | None
    """(V, 3) float32 or None"""
    material_indices: np.ndarray
    """(F,) int32 into ``materials``"""
    materials: list[Material] = field(default_factory=list)
    observed: np.ndarray | None = None
    """(V,) float32 from the custom attribute ``_OBSERVED`` (1 seen by a camera, 0 completed), or None"""


def _chunks(path: Path, blob: bytes) -> tuple[dict, bytes]:
    if len(blob) < 20 or blob[:4] != b"glTF":
        raise GLBError(f"{path} is not a GLB file (bad header)")
    _, version, length = struct.unpack_from("<4sII", blob, 0)
    if version != 2 or length != len(blob):
        raise GLBError(f"{path}: GLB version {version} or file size {len(blob)} != {length} is not supported")
    offset, doc, binary = 12, None, b""
    while offset + 8 <= len(blob):
        chunk_length, chunk_type = struct.unpack_from("<II", blob, offset)
        chunk = blob[offset + 8 : offset + 8 + chunk_length]
        if chunk_type == 0x4E4F534A:  # JSON
            doc = json.loads(chunk.decode("utf-8"))
        elif chunk_type == 0x004E4942:  # BIN
            binary = chunk
        offset += 8 + chunk_length
    if doc is None:
        raise GLBError(f"{path}: GLB has no JSON chunk")
    return doc, binary


class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.doc, self.binary = _chunks(path, path.read_bytes())
        self._textures: dict[int, Texture] = {}

    def buffer_view(self, index: int) -> memoryview:
        view = self.doc["bufferViews"][index]
        if view.get("buffer", 0) != 0:
            raise GLBError(f"{self.path}: external buffers are not supported")
        start = view.get("byteOffset", 0)
        return memoryview(self.binary)[start : start + view["byteLength"]]

    def accessor(self, index: int) -> np.ndarray:
        acc = self.doc["accessors"][index]
        if "sparse" in acc:
            raise GLBError(f"{self.path}: sparse accessors are not supported")
        dtype = np.dtype(_COMPONENT[acc["componentType"]])
        width = _WIDTH[acc["type"]]
        count = acc["count"]
        view_index = acc.get("bufferView")
        if view_index is None:
            return np.zeros((count, width), dtype=dtype)
        view = self.doc["bufferViews"][view_index]
        data = self.buffer_view(view_index)
        stride = view.get("byteStride") or dtype.itemsize * width
        offset = acc.get("byteOffset", 0)
        rows = np.ndarray((count, width), dtype=dtype, buffer=data, offset=offset, strides=(stride, dtype.itemsize))
        out = rows.copy()
        if acc.get("normalized") and dtype.kind in "iu":
            out = out.astype(np.float32) / np.iinfo(dtype).max
        return out

    def texture(self, info: dict | None) -> Texture | None:
        if not info:
            return None
        index = info["index"]
        if index not in self._textures:
            source = self.doc["textures"][index].get("source")
            image = self.doc["images"][source]
            if "bufferView" not in image:
                raise GLBError(f"{self.path}: image {source} is not embedded in the GLB")
            self._textures[index] = Texture(
                data=bytes(self.buffer_view(image["bufferView"])),
                mime_type=image.get("mimeType", "image/png"),
                name=image.get("name") or f"{self.path.stem}_image{source}",
            )
        return self._textures[index]

    def material(self, index: int) -> Material:
        mat = self.doc["materials"][index]
        pbr = mat.get("pbrMetallicRoughness", {})
        return Material(
            name=mat.get("name") or f"{self.path.stem}_material{index}",
            base_color_factor=tuple(pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0))),
            metallic_factor=float(pbr.get("metallicFactor", 1.0)),
            roughness_factor=float(pbr.get("roughnessFactor", 1.0)),
            base_color_texture=self.texture(pbr.get("baseColorTexture")),
            metallic_roughness_texture=self.texture(pbr.get("metallicRoughnessTexture")),
        )


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major on disk
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    matrix = np.eye(4)
    matrix[:3, :3] = rotation * np.asarray(node.get("scale", (1.0, 1.0, 1.0)))
    matrix[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return matrix


def read_glb(path: str | Path) -> MeshData:
    """All triangle primitives of ``path`` merged into one mesh in the object frame."""
    path = Path(path)
    try:
        reader = _Reader(path)
    except OSError as exc:
        raise GLBError(f"{path} cannot be read ({exc})") from exc
    doc = reader.doc
    scene = doc.get("scenes", [{}])[doc.get("scene", 0)] if doc.get("scenes") else {}
    roots = scene.get("nodes", range(len(doc.get("nodes", []))))
    placed = []  # (mesh index, world matrix in glTF axes)
    stack = [(i, np.eye(4)) for i in roots]
    while stack:
        index, parent = stack.pop()
        node = doc["nodes"][index]
        world = parent @ _node_matrix(node)
        if "mesh" in node:
            placed.append((node["mesh"], world))
        stack.extend((child, world) for child in node.get("children", []))
    if not placed:
        raise GLBError(f"{path} contains no mesh")

    vertices, triangles, uvs, normals, mat_ids, observed = [], [], [], [], [], []
    materials: list[Material] = []
    material_slot: dict = {}
    base = 0
    for mesh_index, world in placed:
        to_object = GLTF_TO_OBJECT @ world
        normal_matrix = np.linalg.inv(to_object[:3, :3]).T
        for prim in doc["meshes"][mesh_index]["primitives"]:
            if prim.get("mode", _TRIANGLES) != _TRIANGLES:
                raise GLBError(f"{path}: only triangle primitives are supported")
            attrs = prim["attributes"]
            positions = reader.accessor(attrs["POSITION"]).astype(np.float64)
            count = len(positions)
            if "indices" in prim:
                tris = reader.accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
            else:
                tris = np.arange(count, dtype=np.int64).reshape(-1, 3)
            vertices.append(positions @ to_object[:3, :3].T + to_object[:3, 3])
            triangles.append(tris + base)
            uvs.append(reader.accessor(attrs["TEXCOORD_0"]) if "TEXCOORD_0" in attrs else np.zeros((count, 2)))
            if "NORMAL" in attrs:
                n = reader.accessor(attrs["NORMAL"]).astype(np.float64) @ normal_matrix.T
                normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
            else:
                normals.append(None)
            observed.append(reader.accessor(attrs["_OBSERVED"]).reshape(-1) if "_OBSERVED" in attrs else None)
            key = prim.get("material")
            if key not in material_slot:
                material_slot[key] = len(materials)
                materials.append(reader.material(key) if key is not None else Material(name=f"{path.stem}_default"))
            mat_ids.append(np.full(len(tris), material_slot[key], dtype=np.int32))
            base += count
    has_uv = any("TEXCOORD_0" in p["attributes"] for m, _ in placed for p in doc["meshes"][m]["primitives"])
    return MeshData(
        vertices=np.concatenate(vertices).astype(np.float32),
        triangles=np.concatenate(triangles).astype(np.int32),
        uvs=np.concatenate(uvs).astype(np.float32) if has_uv else None,
        normals=None if any(n is None for n in normals) else np.concatenate(normals).astype(np.float32),
        material_indices=np.concatenate(mat_ids),
        materials=materials,
        observed=None if any(o is None for o in observed) else np.concatenate(observed).astype(np.float32),
    )
