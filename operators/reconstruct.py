"""Reconstruct Scene (modal, or blocking in background mode) and Cancel."""

import bpy

from ..fire3d_blender import backend_client, importer, jobs, preferences


class FIRE3D_OT_reconstruct_scene(bpy.types.Operator):
    """Reconstruct the chosen clip into separate, textured, simulation-ready objects"""

    bl_idname = "fire3d.reconstruct_scene"
    bl_label = "Reconstruct Scene"
    bl_options = {"REGISTER", "UNDO"}

    clip: bpy.props.StringProperty(
        name="Clip", description="Clip to reconstruct; empty: the one chosen in the FIRE3D panel",
        subtype="FILE_PATH", options={"SKIP_SAVE"},
    )

    _timer = None
    _job = None  # the SceneJob this modal run drives

    @classmethod
    def poll(cls, context):
        return context.scene is not None and jobs.active_job() is None

    def _start(self, context) -> jobs.SceneJob | None:
        clip = bpy.path.abspath(self.clip) if self.clip else context.scene.fire3d.clip_path()
        job = jobs.SceneJob(context.scene, clip, preferences.settings(context))
        try:
            job.start()
        except backend_client.BackendError as exc:
            context.scene.fire3d.error = str(exc)
            self.report({"ERROR"}, str(exc))
            return None
        return job

    def _finish(self, job: jobs.SceneJob) -> set:
        if job.error_code == "cancelled":
            self.report({"WARNING"}, "Reconstruction cancelled; nothing was added")
            return {"CANCELLED"}
        if job.error:
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        props = job.scene.fire3d
        self.report({"INFO"}, f"FIRE3D: {props.last_objects} objects imported from {props.last_scene}")
        return {"FINISHED"}

    def execute(self, context):
        """Blocking: background mode, scripts and batch runs."""
        job = self._start(context)
        if job is None:
            return {"CANCELLED"}
        job.run_blocking()
        return self._finish(job)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        self._job = self._start(context)
        if self._job is None:
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        finished = self._job.step()
        for area in context.screen.areas if context.screen else ():
            if area.type in ("VIEW_3D", "OUTLINER"):
                area.tag_redraw()
        if not finished:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        return self._finish(self._job)


class FIRE3D_OT_cancel(bpy.types.Operator):
    """Stop the running reconstruction; what it imported so far is removed"""

    bl_idname = "fire3d.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return jobs.active_job() is not None

    def execute(self, context):
        jobs.active_job().cancel()
        return {"FINISHED"}


class FIRE3D_OT_go_on(bpy.types.Operator):
    """Reconstruct this capture despite what the capture check found"""

    bl_idname = "fire3d.go_on"
    bl_label = "Go On"

    @classmethod
    def poll(cls, context):
        job = jobs.active_job()
        return job is not None and context.scene.fire3d.check_waiting

    def execute(self, context):
        jobs.active_job().go_on()
        return {"FINISHED"}


class FIRE3D_OT_show_observed(bpy.types.Operator):
    """Show which surfaces of the reconstructed objects a camera saw (white) and which were completed (black)"""

    bl_idname = "fire3d.show_observed"
    bl_label = "Seen vs Guessed"

    def execute(self, context):
        shading = context.space_data.shading if context.space_data and context.space_data.type == "VIEW_3D" else None
        if shading is None:
            self.report({"ERROR"}, "Use this from a 3D Viewport")
            return {"CANCELLED"}
        if shading.type == "SOLID" and shading.color_type == "VERTEX":
            shading.color_type = "TEXTURE"  # the second click goes back to the textures
            return {"FINISHED"}
        for obj in context.scene.objects:
            attributes = getattr(obj.data, "color_attributes", None)
            if "fire3d_id" in obj and attributes is not None and importer.OBSERVED_ATTRIBUTE in attributes:
                attributes.active_color = attributes[importer.OBSERVED_ATTRIBUTE]
        shading.type, shading.color_type = "SOLID", "VERTEX"
        return {"FINISHED"}


classes = (FIRE3D_OT_reconstruct_scene, FIRE3D_OT_cancel, FIRE3D_OT_go_on, FIRE3D_OT_show_observed)
register, unregister = bpy.utils.register_classes_factory(classes)
