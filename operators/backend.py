"""Backend start/stop, Check backend (versions and device) and Set up backend."""

import bpy

from ..fire3d_blender import backend_client, jobs, preferences, setup_env

_setup = setup_env.SetupStatus()


class FIRE3D_OT_backend_start(bpy.types.Operator):
    """Start the FIRE3D backend process now (otherwise it starts with the first job)"""

    bl_idname = "fire3d.backend_start"
    bl_label = "Start Backend"

    def execute(self, context):
        try:
            jobs.backend(preferences.settings(context).backend_python)
        except backend_client.BackendError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class FIRE3D_OT_backend_stop(bpy.types.Operator):
    """Stop the FIRE3D backend process (a running job is cancelled)"""

    bl_idname = "fire3d.backend_stop"
    bl_label = "Stop Backend"

    def execute(self, context):
        jobs.stop_backend()
        return {"FINISHED"}


class FIRE3D_OT_check_backend(bpy.types.Operator):
    """Start the backend and report its Python, library versions and compute device"""

    bl_idname = "fire3d.check_backend"
    bl_label = "Check Backend"

    @classmethod
    def poll(cls, context):
        return jobs.active_job() is None  # its answer would be read from the running job's event stream

    def execute(self, context):
        try:
            info = jobs.backend(preferences.settings(context).backend_python).request_version()
        except backend_client.BackendError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report(
            {"INFO"},
            f"FIRE3D backend: Python {info.get('python')}, torch {info.get('torch') or 'missing'}, "
            f"Open3D {info.get('open3d') or 'missing'}, native {info.get('native') or 'not built'}, "
            f"device {info.get('device')}",
        )
        return {"FINISHED"}


def _show_setup_progress():
    """Timer: copy the worker's status into the window manager for the preferences to draw."""
    wm = bpy.context.window_manager
    wm.fire3d_setup.running = _setup.running
    wm.fire3d_setup.fraction = _setup.fraction
    wm.fire3d_setup.message = _setup.message
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == "PREFERENCES":
                area.tag_redraw()
    return 0.5 if _setup.running else None


class FIRE3D_OT_setup_backend(bpy.types.Operator):
    """Create the backend environment beside the extension (downloads the Python packages with pip)"""

    bl_idname = "fire3d.setup_backend"
    bl_label = "Set up Backend"

    @classmethod
    def poll(cls, context):
        return not _setup.running

    def execute(self, context):
        try:
            thread = setup_env.run_setup(_setup)
        except FileNotFoundError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if bpy.app.background:
            thread.join()
            _show_setup_progress()
            self.report({"ERROR"} if _setup.failed else {"INFO"}, _setup.message)
            return {"CANCELLED"} if _setup.failed else {"FINISHED"}
        bpy.app.timers.register(_show_setup_progress, first_interval=0.2)
        return {"FINISHED"}


classes = (FIRE3D_OT_backend_start, FIRE3D_OT_backend_stop, FIRE3D_OT_check_backend, FIRE3D_OT_setup_backend)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()


def unregister():
    if bpy.app.timers.is_registered(_show_setup_progress):
        bpy.app.timers.unregister(_show_setup_progress)
    _unregister_classes()
