"""Add-on preferences: where the backend is, how it computes, where jobs go."""

import bpy

from . import backend_client, config_schema

ADDON_ID = __package__.rpartition(".")[0]
"""The extension's module name (``bl_ext.<repo>.fire3d`` when installed), the preferences' key."""


def default_job_folder() -> str:
    import tempfile
    from pathlib import Path

    return str(Path(tempfile.gettempdir()) / "fire3d_jobs")


ENGINE_LABELS = {"auto": "Auto", "geometric": "Geometric", "learned": "Learned"}
DEVICE_LABELS = {"auto": "Auto", "cpu": "CPU", "cuda": "CUDA"}


class FIRE3D_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    backend_python: bpy.props.StringProperty(
        name="Backend Python",
        description="Python interpreter of the FIRE3D backend environment; empty: the environment set up "
        "beside the extension (build/venv-backend)",
        subtype="FILE_PATH",
    )
    # Defaults, choices and descriptions of backend settings come from the backend's own configuration
    # (config_schema.json); only labels are written here.
    device: bpy.props.EnumProperty(
        name="Device", description=config_schema.describe("device"),
        items=config_schema.enum_items("device", DEVICE_LABELS), default=config_schema.default("device"),
    )
    engine: bpy.props.EnumProperty(
        name="Engine", description=config_schema.describe("engine"),
        items=config_schema.enum_items("engine", ENGINE_LABELS), default=config_schema.default("engine"),
    )
    checkpoint_dir: bpy.props.StringProperty(
        name="Checkpoint Folder", description=config_schema.describe("checkpoint"), subtype="DIR_PATH",
    )
    job_folder: bpy.props.StringProperty(
        name="Job Folder",
        description="Where reconstructed scene folders are written; empty: the system temporary folder",
        subtype="DIR_PATH",
    )
    texture_size: bpy.props.EnumProperty(
        name="Texture Size", description=config_schema.describe("meshing.texture_size"),
        items=config_schema.enum_items("meshing.texture_size"),
        default=str(config_schema.default("meshing.texture_size")),
    )
    max_faces: bpy.props.IntProperty(
        name="Face Budget", description=config_schema.describe("meshing.max_faces"),
        default=config_schema.default("meshing.max_faces"), min=config_schema.minimum("meshing.max_faces"),
    )
    hang_timeout_s: bpy.props.IntProperty(
        name="Backend Timeout", description="Seconds without any answer before the backend counts as hung",
        default=600, min=5, subtype="TIME_ABSOLUTE",
    )

    def resolved_backend_python(self) -> str:
        if self.backend_python:
            return bpy.path.abspath(self.backend_python)
        default = backend_client.default_backend_python()
        return str(default) if default else ""

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        col = layout.column()
        col.prop(self, "backend_python")
        if not self.backend_python:
            found = self.resolved_backend_python()
            col.label(text=f"Using {found}" if found else "No backend environment found: press Set up backend",
                      icon="CHECKMARK" if found else "ERROR")
        row = col.row(align=True)
        row.operator("fire3d.check_backend", icon="PLUGIN")
        row.operator("fire3d.setup_backend", icon="IMPORT")
        status = context.window_manager.fire3d_setup if hasattr(context.window_manager, "fire3d_setup") else None
        if status is not None and (status.running or status.message):
            if status.running:
                col.progress(factor=status.fraction, text=status.message)
            else:
                col.label(text=status.message)
        col.separator()
        col.prop(self, "device")
        col.prop(self, "engine")
        col.prop(self, "checkpoint_dir")
        col.prop(self, "job_folder")
        col.prop(self, "texture_size")
        col.prop(self, "max_faces")
        col.prop(self, "hang_timeout_s")


class Settings:
    """The preferences as plain values; the backend's defaults when the add-on is not enabled."""

    def __init__(self, prefs: FIRE3D_AddonPreferences | None):
        self.backend_python = prefs.resolved_backend_python() if prefs else str(
            backend_client.default_backend_python() or ""
        )
        self.device = prefs.device if prefs else config_schema.default("device")
        self.engine = prefs.engine if prefs else config_schema.default("engine")
        self.checkpoint_dir = bpy.path.abspath(prefs.checkpoint_dir) if prefs and prefs.checkpoint_dir else ""
        self.job_folder = bpy.path.abspath(prefs.job_folder) if prefs and prefs.job_folder else default_job_folder()
        self.texture_size = int(prefs.texture_size) if prefs else config_schema.default("meshing.texture_size")
        self.max_faces = prefs.max_faces if prefs else config_schema.default("meshing.max_faces")
        self.hang_timeout_s = float(prefs.hang_timeout_s) if prefs else 600.0

    def backend_options(self) -> dict:
        """The ``options`` of a reconstruct request: only what differs from the backend's defaults."""
        return config_schema.changed_options({
            "engine": self.engine, "device": self.device, "checkpoint": self.checkpoint_dir or None,
            "meshing.texture_size": self.texture_size, "meshing.max_faces": self.max_faces,
            # An artist at the panel is asked before a flawed capture's long stages run; a batch run is not.
            "capture.check": "report" if bpy.app.background else "ask",
        })


def settings(context=None) -> Settings:
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    return Settings(addon.preferences if addon else None)


classes = (FIRE3D_AddonPreferences,)
register, unregister = bpy.utils.register_classes_factory(classes)
