"""Per-scene state drawn by the panel: the clip to reconstruct, job progress, last result."""

from pathlib import Path

import bpy


def movie_clip_input(clip: bpy.types.MovieClip | None) -> str:
    """The file (a video) or folder (an image sequence, whose clip names its first image) the backend reads."""
    if clip is None or not clip.filepath:
        return ""
    path = bpy.path.abspath(clip.filepath)
    return str(Path(path).parent) if clip.source == "SEQUENCE" else path


class FIRE3D_SceneProperties(bpy.types.PropertyGroup):
    source: bpy.props.EnumProperty(
        name="Clip",
        items=[
            ("FILE", "File", "A video or a single image"),
            ("FOLDER", "Folder", "An image sequence or an RGB-D capture folder"),
            ("MOVIECLIP", "Movie Clip", "A clip loaded in the Movie Clip Editor"),
        ],
        default="FILE",
    )
    clip_file: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    clip_folder: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH")
    movie_clip: bpy.props.PointerProperty(name="Movie Clip", type=bpy.types.MovieClip)

    running: bpy.props.BoolProperty(name="Running", default=False)
    stage: bpy.props.StringProperty(name="Stage")
    progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR")
    error: bpy.props.StringProperty(name="Error")
    last_objects: bpy.props.IntProperty(name="Objects", default=-1)
    last_scene: bpy.props.StringProperty(name="Scene Folder", subtype="DIR_PATH")
    last_timings: bpy.props.StringProperty(name="Timings", description="stage=seconds pairs, comma separated")
    check_findings: bpy.props.StringProperty(name="Capture Check",
                                             description="The capture check's findings, one per line")
    check_waiting: bpy.props.BoolProperty(
        name="Waiting", description="The capture check found a problem: the job waits for Go on or Cancel")

    def clip_path(self) -> str:
        """Absolute path of the chosen clip, or "" when none is chosen."""
        if self.source == "FILE":
            path = self.clip_file
        elif self.source == "FOLDER":
            path = self.clip_folder
        else:
            return movie_clip_input(self.movie_clip)
        return bpy.path.abspath(path) if path else ""


class FIRE3D_SetupStatus(bpy.types.PropertyGroup):
    """Progress of "Set up backend" (window-manager level: not saved with the .blend)."""

    running: bpy.props.BoolProperty()
    fraction: bpy.props.FloatProperty(min=0.0, max=1.0)
    message: bpy.props.StringProperty()


classes = (FIRE3D_SceneProperties, FIRE3D_SetupStatus)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.fire3d = bpy.props.PointerProperty(type=FIRE3D_SceneProperties)
    bpy.types.WindowManager.fire3d_setup = bpy.props.PointerProperty(type=FIRE3D_SetupStatus)


def unregister():
    del bpy.types.WindowManager.fire3d_setup
    del bpy.types.Scene.fire3d
    _unregister_classes()
