"""Import Scene: any existing FIRE3D scene folder, through the same importer as a live job."""

import bpy

from ..fire3d_blender import importer
from ..fire3d_blender.scene_format import SceneFormatError


class FIRE3D_OT_import_scene(bpy.types.Operator):
    """Import a FIRE3D scene folder (scene.json and objects/*.glb)"""

    bl_idname = "fire3d.import_scene"
    bl_label = "Import FIRE3D Scene"
    bl_options = {"REGISTER", "UNDO"}

    directory: bpy.props.StringProperty(name="Scene Folder", subtype="DIR_PATH")
    filter_folder: bpy.props.BoolProperty(default=True, options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            scene_import, manifest = importer.import_scene_folder(context.scene, bpy.path.abspath(self.directory))
        except SceneFormatError as exc:  # every failure of an import (GLB errors included); the scene is unchanged
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        props = context.scene.fire3d
        props.last_objects = sum(entry.kind == "object" for entry in manifest.objects)
        props.last_scene = str(manifest.folder)
        props.last_timings = ", ".join(f"{k}={v:.2f}" for k, v in manifest.timings_s.items())
        props.error = ""
        self.report({"INFO"}, f"Imported {len(scene_import.objects)} objects into {scene_import.collection.name}")
        return {"FINISHED"}


classes = (FIRE3D_OT_import_scene,)
register, unregister = bpy.utils.register_classes_factory(classes)
