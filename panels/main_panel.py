"""View3D > Sidebar > FIRE3D: clip, options, progress, last result, errors."""

import bpy

from ..fire3d_blender import camera_track, preferences


class FIRE3D_PT_reconstruct(bpy.types.Panel):
    bl_label = "FIRE3D"
    bl_idname = "FIRE3D_PT_reconstruct"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "FIRE3D"

    def draw(self, context):
        layout = self.layout
        props = context.scene.fire3d
        layout.prop(props, "source", expand=True)
        if props.source == "FILE":
            layout.prop(props, "clip_file", text="")
        elif props.source == "FOLDER":
            layout.prop(props, "clip_folder", text="")
        else:
            layout.prop(props, "movie_clip", text="")
            clip = props.movie_clip
            if camera_track.has_solved_camera(clip):
                reconstruction = clip.tracking.reconstruction
                layout.label(text=f"Solved camera: {len(reconstruction.cameras)} frames, "
                                  f"{reconstruction.average_error:.2f} px, used instead of estimating",
                             icon="TRACKING")
            elif clip is not None:
                layout.label(text="No solved camera: the backend estimates it", icon="INFO")

        addon = context.preferences.addons.get(preferences.ADDON_ID)
        if addon is not None:
            col = layout.column(align=True)
            col.use_property_split = True
            col.prop(addon.preferences, "engine")
            col.prop(addon.preferences, "texture_size")
            col.prop(addon.preferences, "max_faces")

        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("fire3d.reconstruct_scene", icon="SCENE_DATA")
        row.operator("fire3d.cancel", text="", icon="CANCEL")
        if props.running:
            layout.progress(factor=props.progress, text=props.stage or "working")
        if props.check_findings:
            box = layout.box()
            box.label(text="Capture check", icon="ERROR" if props.check_waiting else "INFO")
            for line in props.check_findings.splitlines()[:6]:
                box.label(text=line)
            if props.check_waiting:
                row = box.row(align=True)
                row.operator("fire3d.go_on", icon="PLAY")
                row.operator("fire3d.cancel", icon="CANCEL")
        if props.error:
            box = layout.box()
            box.alert = True
            for index, line in enumerate(props.error.splitlines()[:8]):
                box.label(text=line, icon="ERROR" if index == 0 else "BLANK1")
        row = layout.row(align=True)
        row.operator("fire3d.import_scene", icon="IMPORT")
        row.operator("fire3d.show_observed", icon="HIDE_OFF")
        if props.last_objects >= 0:
            box = layout.box()
            box.label(text=f"Last job: {props.last_objects} objects", icon="INFO")
            for pair in filter(None, props.last_timings.split(", ")):
                stage, _, seconds = pair.partition("=")
                box.label(text=f"{stage}: {seconds} s")


classes = (FIRE3D_PT_reconstruct,)
register, unregister = bpy.utils.register_classes_factory(classes)
