"""A small bpy-free reader for the GLB files of a scene folder (glTF 2.0 binary).

Reads triangle primitives of every node (node transforms applied), their PBR material
factors and textures (image bytes, left encoded for Blender to decode lazily), and maps
glTF's +Y-up axes back to the object frame: glTF (x, y, z) → object (x, −z, y) (DESIGN.md).
"""

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .scene_format import SceneFormatError, nesting_depth

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_TRIANGLES = 4
_FLOAT = 5126
_INDEX_TYPES = (5121, 5123, 5125)  # glTF: indices are unsigned
MAX_ELEMENTS = 1 << 27
"""Vertices (or data-less accessor elements) a GLB may declare: far above any FIRE3D object."""
MAX_GLB_BYTES = 2 << 30
MAX_JSON_DEPTH = 64
"""Deepest JSON nesting read, checked before parsing; real glTF documents are about 6 deep."""
# glTF (x, y, z) -> object frame (x, -z, y)
GLTF_TO_OBJECT = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


class GLBError(SceneFormatError):
    """A GLB that cannot be read; the message names the file. A SceneFormatError, the importer's one error."""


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
    while offset < len(blob):
        if offset + 8 > len(blob):
            raise GLBError(f"{path}: a chunk header is cut off at byte {offset}; the file is damaged")
        chunk_length, chunk_type = struct.unpack_from("<II", blob, offset)
        if offset + 8 + chunk_length > len(blob):
            raise GLBError(f"{path}: a chunk of {chunk_length} bytes at byte {offset} runs past the end of the "
                           f"file ({len(blob)} bytes); the file is damaged")
        chunk = blob[offset + 8 : offset + 8 + chunk_length]
        if chunk_type == 0x4E4F534A and doc is None:  # JSON
            doc = _json_chunk(path, chunk)
        elif chunk_type == 0x004E4942 and not binary:  # BIN
            binary = chunk
        offset += 8 + chunk_length
    if doc is None:
        raise GLBError(f"{path}: GLB has no JSON chunk")
    return doc, binary


def _json_chunk(path: Path, chunk: bytes) -> dict:
    if nesting_depth(chunk) > MAX_JSON_DEPTH:
        raise GLBError(f"{path}: the JSON chunk is nested more than {MAX_JSON_DEPTH} levels deep")
    try:
        doc = json.loads(chunk.decode("utf-8"))
    except RecursionError:
        raise GLBError(f"{path}: the JSON chunk is nested too deeply") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise GLBError(f"{path}: the JSON chunk is not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise GLBError(f"{path}: the JSON chunk is not a JSON object")
    return doc


class _Reader:
    """The JSON and binary chunks of one GLB, with every lookup checked against them."""

    def __init__(self, path: Path):
        self.path = path
        if path.stat().st_size > MAX_GLB_BYTES:
            raise GLBError(f"{path} is larger than {MAX_GLB_BYTES >> 30} GB; FIRE3D objects are far smaller")
        self.doc, self.binary = _chunks(path, path.read_bytes())
        self._textures: dict[int, Texture] = {}

    def fail(self, message: str) -> GLBError:
        return GLBError(f"{self.path}: {message}; the file is damaged or was not written by FIRE3D")

    def index(self, value, what: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(f"{what} must be an index (a whole number), got {value!r:.40}")
        return value

    def item(self, array: str, index, what: str) -> dict:
        """``doc[array][index]`` as a JSON object, else a GLBError naming ``what``."""
        items = self.doc.get(array)
        index = self.index(index, what)
        if not isinstance(items, list) or not 0 <= index < len(items):
            count = len(items) if isinstance(items, list) else 0
            raise self.fail(f"{what} refers to {array}[{index}], but there are {count}")
        if not isinstance(items[index], dict):
            raise self.fail(f"{array}[{index}] is not a JSON object")
        return items[index]

    def whole(self, obj: dict, key: str, default, what: str, low: int = 0, high: int = 1 << 62) -> int:
        value = obj.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.fail(f"{what}.{key} must be a whole number in [{low}, {high}], got {value!r}")
        return value

    def buffer_view(self, index) -> tuple[memoryview, dict]:
        view = self.item("bufferViews", index, "a bufferView reference")
        if view.get("buffer", 0) != 0:
            raise GLBError(f"{self.path}: external buffers are not supported")
        start = self.whole(view, "byteOffset", 0, f"bufferViews[{index}]")
        length = self.whole(view, "byteLength", None, f"bufferViews[{index}]")
        if start + length > len(self.binary):
            raise self.fail(f"bufferViews[{index}] spans bytes {start}..{start + length} of a {len(self.binary)}-byte "
                            "binary chunk")
        return memoryview(self.binary)[start : start + length], view

    def accessor(self, index, what: str, types: tuple[str, ...], components: tuple[int, ...] = tuple(_COMPONENT),
                 count: int | None = None) -> np.ndarray:
        """Accessor ``index`` as a (count, width) array, checked against its buffer view and ``types``."""
        acc = self.item("accessors", index, what)
        where = f"accessors[{index}] ({what})"
        if "sparse" in acc:
            raise GLBError(f"{self.path}: sparse accessors are not supported")
        component = acc.get("componentType")
        if component not in components or isinstance(component, bool):
            raise self.fail(f"{where} has componentType {component!r:.40}; expected one of {list(components)}")
        if acc.get("type") not in types:
            raise self.fail(f"{where} has type {acc.get('type')!r:.40}; expected one of {list(types)}")
        dtype = np.dtype(_COMPONENT[component])
        width = _WIDTH[acc["type"]]
        n = self.whole(acc, "count", None, where)
        if count is not None and n != count:
            raise self.fail(f"{where} has {n} elements, but the primitive has {count} vertices")
        view_index = acc.get("bufferView")
        if view_index is None:
            if n * width > MAX_ELEMENTS:
                raise self.fail(f"{where} declares {n} elements without data")
            return np.zeros((n, width), dtype=dtype)
        data, view = self.buffer_view(view_index)
        element = dtype.itemsize * width
        stride = self.whole(view, "byteStride", 0, f"bufferViews[{view_index}]", 0, 252) or element
        offset = self.whole(acc, "byteOffset", 0, where)
        if stride < element or offset % dtype.itemsize or stride % dtype.itemsize:
            raise self.fail(f"{where}: byteStride {stride} / byteOffset {offset} do not fit {element}-byte elements")
        if n and offset + (n - 1) * stride + element > len(data):
            raise self.fail(f"{where}: {n} elements from byte {offset} with stride {stride} run past the end of "
                            f"bufferViews[{view_index}] ({len(data)} bytes)")
        if not n:
            return np.zeros((0, width), dtype=dtype)
        rows = np.ndarray((n, width), dtype=dtype, buffer=data, offset=offset, strides=(stride, dtype.itemsize))
        out = rows.copy()
        if acc.get("normalized") and dtype.kind in "iu":
            out = out.astype(np.float32) / np.iinfo(dtype).max
        if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
            raise self.fail(f"{where} holds NaN or infinite values")
        return out

    def texture(self, info) -> Texture | None:
        if not info:
            return None
        if not isinstance(info, dict):
            raise self.fail("a texture reference is not a JSON object")
        index = self.index(info.get("index"), "a texture reference's index")
        if index not in self._textures:
            source = self.item("textures", index, "a material's texture").get("source")
            image = self.item("images", source, f"textures[{index}].source")
            if "bufferView" not in image:
                raise GLBError(f"{self.path}: image {source} is not embedded in the GLB")
            data, _ = self.buffer_view(image["bufferView"])
            mime = image.get("mimeType", "image/png")
            if mime not in ("image/png", "image/jpeg"):
                raise self.fail(f"images[{source}] has mimeType {mime!r:.40}; expected image/png or image/jpeg")
            self._textures[index] = Texture(
                data=bytes(data), mime_type=mime, name=str(image.get("name") or f"{self.path.stem}_image{source}")
            )
        return self._textures[index]

    def material(self, index) -> Material:
        mat = self.item("materials", index, "a primitive's material")
        pbr = mat.get("pbrMetallicRoughness", {})
        if not isinstance(pbr, dict):
            raise self.fail(f"materials[{index}].pbrMetallicRoughness is not a JSON object")
        return Material(
            name=str(mat.get("name") or f"{self.path.stem}_material{index}"),
            base_color_factor=tuple(self.numbers(pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)), 4,
                                                 f"materials[{index}] baseColorFactor")),
            metallic_factor=self.numbers([pbr.get("metallicFactor", 1.0)], 1, f"materials[{index}] metallicFactor")[0],
            roughness_factor=self.numbers([pbr.get("roughnessFactor", 1.0)], 1,
                                          f"materials[{index}] roughnessFactor")[0],
            base_color_texture=self.texture(pbr.get("baseColorTexture")),
            metallic_roughness_texture=self.texture(pbr.get("metallicRoughnessTexture")),
        )

    def numbers(self, values, n: int, what: str) -> list[float]:
        """Exactly ``n`` finite numbers."""
        if (not isinstance(values, (list, tuple)) or len(values) != n
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
            raise self.fail(f"{what} must be a list of {n} numbers")
        try:
            out = [float(v) for v in values]
        except OverflowError:
            out = [math.inf]
        if not all(math.isfinite(v) for v in out):
            raise self.fail(f"{what} must hold finite numbers")
        return out

    def node_matrix(self, node: dict, index: int) -> np.ndarray:
        where = f"nodes[{index}]"
        if "matrix" in node:
            values = self.numbers(node["matrix"], 16, f"{where}.matrix")
            return np.asarray(values, dtype=np.float64).reshape(4, 4).T  # column-major on disk
        x, y, z, w = self.numbers(node.get("rotation", (0.0, 0.0, 0.0, 1.0)), 4, f"{where}.rotation")
        rotation = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        matrix = np.eye(4)
        matrix[:3, :3] = rotation * np.asarray(self.numbers(node.get("scale", (1.0, 1.0, 1.0)), 3, f"{where}.scale"))
        matrix[:3, 3] = self.numbers(node.get("translation", (0.0, 0.0, 0.0)), 3, f"{where}.translation")
        return matrix

    def placed_meshes(self) -> list[tuple[int, np.ndarray]]:
        """(mesh index, world matrix in glTF axes) of every node with a mesh; a node graph that is not a forest
        (a cycle, or a node with two parents) is refused rather than walked for ever."""
        doc = self.doc
        nodes = doc.get("nodes", [])
        if not isinstance(nodes, list):
            raise self.fail("nodes is not a list")
        scenes = doc.get("scenes")
        if scenes:
            scene = self.item("scenes", doc.get("scene", 0), "the default scene")
            roots = scene.get("nodes", [])
            if not isinstance(roots, list):
                raise self.fail("the scene's nodes is not a list")
        else:  # no scene: every node that is nobody's child is a root
            children = {c for n in nodes if isinstance(n, dict) and isinstance(n.get("children"), list)
                        for c in n["children"] if isinstance(c, int)}
            roots = [i for i in range(len(nodes)) if i not in children]
            if nodes and not roots:
                raise self.fail("every node is another node's child: the node graph has a cycle")
        placed, seen = [], set()
        stack = [(index, np.eye(4)) for index in reversed(roots)]
        while stack:
            index, parent = stack.pop()
            node = self.item("nodes", index, "a scene or node child")
            if index in seen:
                raise self.fail(f"nodes[{index}] is reached twice: the node graph has a cycle or a shared child")
            seen.add(index)
            world = parent @ self.node_matrix(node, index)
            if "mesh" in node:
                self.item("meshes", node["mesh"], f"nodes[{index}].mesh")
                placed.append((node["mesh"], world))
            children = node.get("children", [])
            if not isinstance(children, list):
                raise self.fail(f"nodes[{index}].children is not a list")
            stack.extend((child, world) for child in reversed(children))
        return placed


def _inverse_transpose(m: np.ndarray) -> np.ndarray | None:
    """inv(m).T of a 3x3 matrix from its cofactors (None when singular); np.linalg.inv per object cost
    milliseconds of BLAS start-up on a busy machine."""
    cofactors = np.array([np.cross(m[1], m[2]), np.cross(m[2], m[0]), np.cross(m[0], m[1])])
    det = float(m[0] @ cofactors[0])
    return cofactors / det if abs(det) > 1e-12 else None


def read_glb(path: str | Path) -> MeshData:
    """All triangle primitives of ``path`` merged into one mesh in the object frame.

    Everything read is checked first (chunk lengths, buffer views and accessors against the
    binary chunk, component types, index ranges, the node graph); any problem is a GLBError.
    """
    path = Path(path)
    try:
        reader = _Reader(path)
    except OSError as exc:
        raise GLBError(f"{path} cannot be read ({exc.strerror or exc})") from None
    placed = reader.placed_meshes()
    if not placed:
        raise GLBError(f"{path} contains no mesh")

    vertices, triangles, uvs, normals, mat_ids, observed = [], [], [], [], [], []
    materials: list[Material] = []
    material_slot: dict = {}
    base, has_uv = 0, False
    for mesh_index, world in placed:
        to_object = GLTF_TO_OBJECT @ world
        normal_matrix = _inverse_transpose(to_object[:3, :3])
        if normal_matrix is None:
            raise reader.fail(f"a node placing meshes[{mesh_index}] has a degenerate (zero-scale) transform")
        primitives = reader.item("meshes", mesh_index, "a node's mesh").get("primitives")
        if not isinstance(primitives, list) or not primitives:
            raise reader.fail(f"meshes[{mesh_index}] has no primitives")
        for number, prim in enumerate(primitives):
            where = f"meshes[{mesh_index}].primitives[{number}]"
            if not isinstance(prim, dict) or not isinstance(prim.get("attributes"), dict):
                raise reader.fail(f"{where} has no attributes")
            if prim.get("mode", _TRIANGLES) != _TRIANGLES:
                raise GLBError(f"{path}: only triangle primitives are supported")
            attrs = prim["attributes"]
            if "POSITION" not in attrs:
                raise reader.fail(f"{where} has no POSITION attribute")
            positions = reader.accessor(attrs["POSITION"], f"{where} POSITION", ("VEC3",), (_FLOAT,))
            positions = positions.astype(np.float64)
            count = len(positions)
            if "indices" in prim:
                flat = reader.accessor(prim["indices"], f"{where} indices", ("SCALAR",), _INDEX_TYPES).ravel()
            else:
                flat = np.arange(count, dtype=np.int64)
            if len(flat) % 3:
                raise reader.fail(f"{where} has {len(flat)} vertex indices, not a whole number of triangles")
            if len(flat) and int(flat.max()) >= count:
                raise reader.fail(f"{where} refers to vertex {int(flat.max())}, but it has {count} vertices")
            tris = flat.astype(np.int64).reshape(-1, 3)
            vertices.append(positions @ to_object[:3, :3].T + to_object[:3, 3])
            triangles.append(tris + base)
            if "TEXCOORD_0" in attrs:
                has_uv = True
                uvs.append(reader.accessor(attrs["TEXCOORD_0"], f"{where} TEXCOORD_0", ("VEC2",),
                                           (_FLOAT, 5121, 5123), count))
            else:
                uvs.append(np.zeros((count, 2), dtype=np.float32))
            if "NORMAL" in attrs:
                n = reader.accessor(attrs["NORMAL"], f"{where} NORMAL", ("VEC3",), (_FLOAT,), count)
                n = n.astype(np.float64) @ normal_matrix.T
                normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
            else:
                normals.append(None)
            observed.append(reader.accessor(attrs["_OBSERVED"], f"{where} _OBSERVED", ("SCALAR",), (_FLOAT, 5121, 5123),
                                            count).reshape(-1) if "_OBSERVED" in attrs else None)
            key = prim.get("material")
            if key is not None:
                key = reader.index(key, f"{where}.material")
            if key not in material_slot:
                material_slot[key] = len(materials)
                materials.append(reader.material(key) if key is not None else Material(name=f"{path.stem}_default"))
            mat_ids.append(np.full(len(tris), material_slot[key], dtype=np.int32))
            base += count
            if base > MAX_ELEMENTS:
                raise reader.fail(f"more than {MAX_ELEMENTS} vertices")
    return MeshData(
        vertices=np.concatenate(vertices).astype(np.float32),
        triangles=np.concatenate(triangles).astype(np.int32),
        uvs=np.concatenate(uvs).astype(np.float32) if has_uv else None,
        normals=None if any(n is None for n in normals) else np.concatenate(normals).astype(np.float32),
        material_indices=np.concatenate(mat_ids),
        materials=materials,
        observed=None if any(o is None for o in observed) else np.concatenate(observed).astype(np.float32),
    )
