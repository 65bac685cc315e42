"""Build Blender data from a scene folder: one object per scene.json entry.

The same ``SceneImport`` serves a live job (objects added as each ``object`` event arrives)
and ``fire3d.import_scene`` on an existing folder. Everything lands in a new collection
"FIRE3D <clip name>" with children "Objects" and "Background"; Blender suffixes names that
are taken, and nothing the user already had is renamed or removed. ``discard`` removes
exactly the datablocks this import created, which is how a failed or cancelled job leaves
the user's scene as it was.
"""

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from . import camera_path, glb, materials, physics
from .scene_format import CameraPath, SceneFormatError, SceneManifest, SceneObject, contained_file, read_scene


def as_import_error(exc: Exception, what: str) -> SceneFormatError:
    """``exc`` as the importer's one user-facing error (a SceneFormatError passes through unchanged)."""
    if isinstance(exc, SceneFormatError):
        return exc
    if isinstance(exc, OSError):
        return SceneFormatError(f"{what} could not be read: {exc.strerror or exc} ({exc.filename or ''})")
    return SceneFormatError(f"{what} could not be imported ({type(exc).__name__}: {exc}); the scene was left as it "
                            "was")

OBSERVED_ATTRIBUTE = "fire3d_observed"
"""Colour attribute of every imported mesh whose GLB carries ``_OBSERVED``: white seen, black completed."""


def build_mesh(name: str, data: glb.MeshData) -> bpy.types.Mesh:
    """A Blender mesh from triangles through ``foreach_set`` (no per-vertex Python)."""
    mesh = bpy.data.meshes.new(name)
    n_vertices, n_faces = len(data.vertices), len(data.triangles)
    mesh.vertices.add(n_vertices)
    mesh.loops.add(3 * n_faces)
    mesh.polygons.add(n_faces)
    mesh.vertices.foreach_set("co", data.vertices.ravel())
    corner_vertices = data.triangles.ravel()
    mesh.loops.foreach_set("vertex_index", corner_vertices)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n_faces, 3, dtype=np.int32))
    mesh.polygons.foreach_set("material_index", data.material_indices)
    if data.uvs is not None:
        uv = data.uvs[corner_vertices].copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # glTF v runs down the image, Blender's up
        mesh.uv_layers.new(name="UVMap").data.foreach_set("uv", uv.ravel())
    mesh.update(calc_edges=True)
    mesh.validate(clean_customdata=False)
    if data.observed is not None and len(mesh.vertices) == n_vertices:
        # Seen (white) vs completed (black), for the viewport's Attribute colour mode.
        grey = np.repeat(np.clip(data.observed, 0.0, 1.0)[:, None], 4, axis=1)
        grey[:, 3] = 1.0
        mesh.color_attributes.new(OBSERVED_ATTRIBUTE, "FLOAT_COLOR", "POINT").data.foreach_set(
            "color", grey.astype(np.float32).ravel())
    if data.normals is not None and len(mesh.vertices) == n_vertices:
        mesh.normals_split_custom_set_from_vertices(data.normals)
    else:
        mesh.shade_smooth()
    return mesh


class SceneImport:
    """One import into ``scene``: its collections and every datablock it created."""

    def __init__(self, scene: bpy.types.Scene, clip_name: str, source_job: str = ""):
        self.scene = scene
        self.source_job = source_job
        self.created: list = []
        self.objects: dict[str, bpy.types.Object] = {}
        self.collection = self._new_collection(f"FIRE3D {clip_name}", scene.collection)
        self.objects_collection = self._new_collection("Objects", self.collection)
        self.background_collection = self._new_collection("Background", self.collection)
        self._created_world = False
        self._scene_before: tuple | None = None
        """Scene camera and frame range before this import set its own, restored by ``discard``."""

    def _new_collection(self, name: str, parent: bpy.types.Collection) -> bpy.types.Collection:
        collection = bpy.data.collections.new(name)
        self.created.append(collection)
        parent.children.link(collection)
        return collection

    def _mesh_object(self, name: str, data: glb.MeshData, collection) -> bpy.types.Object:
        mesh = build_mesh(name, data)
        self.created.append(mesh)
        for index, source in enumerate(data.materials):
            mesh.materials.append(materials.build_material(source, f"{name}_{index}" if index else name, self.created))
        obj = bpy.data.objects.new(name, mesh)
        self.created.append(obj)
        collection.objects.link(obj)
        return obj

    def add_object(self, entry: SceneObject, folders: list[Path]) -> bpy.types.Object:
        """Import one scene.json entry; paths resolve against the first of ``folders`` that has them."""

        def read(relative: str) -> glb.MeshData:
            for folder in folders:
                path = contained_file(Path(folder), relative, "mesh", f"object {entry.id}")
                if path is None:
                    continue
                try:
                    return glb.read_glb(path)
                except glb.GLBError:
                    # a job's temporary folder is renamed into place when the job ends, which can be
                    # between finding a file there and opening it: the next folder then holds it
                    if path.exists():
                        raise
            raise SceneFormatError(f"{relative} of object {entry.id} is not in {', '.join(map(str, folders))}")

        if not self._created_world and self.scene.rigidbody_world is None:
            self._created_world = physics.ensure_rigidbody_world(self.scene)
        if self.scene.rigidbody_world.collection is None:  # discard removes it with what else this import made
            self.scene.rigidbody_world.collection = bpy.data.collections.new("RigidBodyWorld")
            self.created.append(self.scene.rigidbody_world.collection)
        collection = self.background_collection if entry.kind == "background" else self.objects_collection
        obj = self._mesh_object(entry.name, read(entry.mesh), collection)
        obj.matrix_world = Matrix(entry.pose.tolist())
        obj["fire3d_id"] = entry.id
        obj["fire3d_kind"] = entry.kind
        obj["fire3d_confidence"] = entry.confidence
        if entry.observed_share is not None:
            obj["fire3d_observed_share"] = entry.observed_share
        if entry.settle_offset_m is not None:  # how far export set it down from where it was seen
            obj["fire3d_settle_offset_m"] = [float(v) for v in entry.settle_offset_m]
        obj["fire3d_job"] = self.source_job
        if entry.obb:
            obj["fire3d_obb_center"] = [float(v) for v in entry.obb.get("center", ())]
            obj["fire3d_obb_rotation"] = [float(v) for row in entry.obb.get("rotation", ()) for v in row]
            obj["fire3d_obb_extents"] = [float(v) for v in entry.obb.get("extents", ())]
        parts = []
        for index, relative in enumerate(entry.physics.collision_parts):
            parts.append(self._mesh_object(f"{entry.name}_collision_{index:02d}", read(relative), collection))
        if entry.physics.collision == "box" and entry.physics.dynamic:
            mesh, centre = physics.box_collision_mesh(f"{entry.name}_collision_box", obj)
            self.created.append(mesh)
            box = bpy.data.objects.new(mesh.name, mesh)
            self.created.append(box)
            collection.objects.link(box)
            box.location = centre
            parts.append(box)
        for part in parts:
            part.parent = obj  # pieces are expressed in the object frame
            part.matrix_parent_inverse = Matrix.Identity(4)
            part.display_type = "WIRE"
            part.hide_render = True
            part["fire3d_collision_part_of"] = entry.id
        physics.apply_physics(obj, entry.physics, parts, self.scene)
        for other in entry.physics.glued_to:  # both list each other: the second to arrive glues
            if other in self.objects and entry.physics.dynamic:
                physics.glue(self.objects[other], obj, self.objects_collection, self.created, self.scene)
        self.objects[entry.id] = obj
        return obj

    def add_camera_path(self, path: CameraPath | None, clip: bpy.types.MovieClip | None = None):
        """The capture's animated camera (scene.json ``cameras``), in this import's collection.

        It becomes the scene camera when the scene has none, or when the clip is a Movie Clip
        (then its frame range is the scene's too, ready to render over the plate).
        """
        if path is None:
            return None
        name = f"{self.collection.name} camera"
        camera = camera_path.build_camera(path, name, self.collection, self.created, clip)
        self._scene_before = (self.scene.camera, self.scene.frame_start, self.scene.frame_end)
        if self.scene.camera is None or clip is not None:
            self.scene.camera = camera
        if clip is not None:
            self.scene.frame_start, self.scene.frame_end = clip.frame_start, clip.frame_start + clip.frame_duration - 1
        return camera

    def discard(self) -> None:
        """Remove everything this import created (objects first, then their data)."""
        if self._scene_before is not None:
            self.scene.camera, self.scene.frame_start, self.scene.frame_end = self._scene_before
            self._scene_before = None
        for kind in (bpy.types.Object, bpy.types.Collection, bpy.types.Mesh, bpy.types.Material, bpy.types.Image,
                     bpy.types.Camera, bpy.types.Action):
            for block in [b for b in self.created if isinstance(b, kind)]:
                collection = {
                    bpy.types.Object: bpy.data.objects,
                    bpy.types.Collection: bpy.data.collections,
                    bpy.types.Mesh: bpy.data.meshes,
                    bpy.types.Material: bpy.data.materials,
                    bpy.types.Image: bpy.data.images,
                    bpy.types.Camera: bpy.data.cameras,
                    bpy.types.Action: bpy.data.actions,
                }[kind]
                collection.remove(block)
        self.created.clear()
        self.objects.clear()
        if self._created_world and self.scene.rigidbody_world is not None:
            world_collection = self.scene.rigidbody_world.collection
            with bpy.context.temp_override(scene=self.scene):
                bpy.ops.rigidbody.world_remove()
            if world_collection is not None and not world_collection.all_objects:
                bpy.data.collections.remove(world_collection)
            self._created_world = False


def import_scene_folder(scene: bpy.types.Scene, folder: str | Path) -> tuple[SceneImport, SceneManifest]:
    """Import a whole scene folder; any failure is a SceneFormatError and leaves ``scene`` as it was."""
    try:
        manifest = read_scene(folder)
    except Exception as exc:
        raise as_import_error(exc, f"the scene folder {folder}") from exc
    job = SceneImport(scene, manifest.clip_name, source_job=str(Path(folder).absolute()))
    entry = None
    try:
        for entry in manifest.objects:
            job.add_object(entry, [manifest.folder])
        entry = None  # what fails now is no object's
        job.add_camera_path(manifest.cameras)
    except BaseException as exc:
        job.discard()
        if isinstance(exc, Exception):
            what = f"object {entry.id} of {manifest.folder}" if entry is not None else str(manifest.folder)
            raise as_import_error(exc, what) from exc
        raise
    return job, manifest
