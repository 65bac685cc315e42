"""Headless FIRE3D: reconstruct a clip (or import a scene folder) and save a .blend.

    blender -b -P fire3d_blender/batch.py -- --input CLIP --output scene.blend [options]
    python fire3d_blender/batch.py -- --input CLIP --output scene.blend [options]   (pip ``bpy``)

Options: --engine, --device, --checkpoint, --texture-size, --max-faces, --job-folder,
--backend-python, --timeout, --preview out.png (a small Workbench render of the result),
and --scene FOLDER instead of --input to import an existing scene folder. Exits 0 on success,
1 with the backend's message on stderr on failure, 2 on bad arguments.

This file runs as a script, not as part of a package. It uses the FIRE3D extension already
enabled in Blender when there is one, and otherwise enables the extension it belongs to
(the folder above this file, whatever that folder is called) under the module name
``fire3d_local``, so the extension's relative imports work.
"""

import argparse
import atexit
import math
import os
import sys
import tempfile
from pathlib import Path

import bpy

ALIAS = "fire3d_local"


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="batch.py", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", help="clip: video, image folder or RGB-D capture folder")
    source.add_argument("--scene", help="an existing FIRE3D scene folder to import instead")
    parser.add_argument("--output", required=True, help=".blend file to write")
    parser.add_argument("--engine", choices=("auto", "geometric", "learned"))
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--checkpoint", help="checkpoint folder of the learned engine")
    parser.add_argument("--texture-size", choices=("512", "1024", "2048"))
    parser.add_argument("--max-faces", type=int)
    parser.add_argument("--job-folder", help="where the scene folder is written")
    parser.add_argument("--backend-python", help="interpreter of the backend environment")
    parser.add_argument("--timeout", type=int, help="seconds without an answer before the backend counts as hung")
    parser.add_argument("--preview", help="also render a small preview PNG here")
    return parser.parse_args(argv)


def enable_extension():
    """The enabled FIRE3D package (installed, or this repository under ``ALIAS``)."""
    import addon_utils

    for module in addon_utils.modules():
        if module.__name__.endswith("fire3d") or module.__name__ == ALIAS:
            loaded, enabled = addon_utils.check(module.__name__)
            if enabled and loaded:
                return sys.modules[module.__name__]
    root = Path(__file__).resolve().parent.parent
    alias_dir = Path(tempfile.mkdtemp(prefix="fire3d-batch-"))
    link = alias_dir / ALIAS
    link.symlink_to(root, target_is_directory=True)
    atexit.register(lambda: (link.unlink(), alias_dir.rmdir()))
    sys.path.insert(0, str(alias_dir))

    def fail(exc):
        raise exc

    addon_utils.enable(ALIAS, default_set=True, handle_error=fail)
    return sys.modules[ALIAS]


def configure(extension, args: argparse.Namespace) -> None:
    prefs = bpy.context.preferences.addons[extension.__name__].preferences
    for name, value in (
        ("engine", args.engine), ("device", args.device), ("checkpoint_dir", args.checkpoint),
        ("texture_size", args.texture_size), ("max_faces", args.max_faces), ("job_folder", args.job_folder),
        ("backend_python", args.backend_python), ("hang_timeout_s", args.timeout),
    ):
        if value is not None:
            setattr(prefs, name, os.path.abspath(value) if name in ("checkpoint_dir", "job_folder", "backend_python")
                    else value)


def render_preview(collection: bpy.types.Collection, path: str) -> None:
    """A 480×360 Workbench render (works headless, no GPU) from a camera framing ``collection``."""
    import numpy as np
    from mathutils import Vector

    scene = bpy.context.scene
    corners = np.array(
        [obj.matrix_world @ Vector(corner) for obj in collection.all_objects if obj.type == "MESH"
         for corner in obj.bound_box]
    )
    low, high = corners.min(axis=0), corners.max(axis=0)
    centre, radius = (low + high) / 2, max(float(np.linalg.norm(high - low)) / 2, 0.5)
    camera_data = bpy.data.cameras.new("FIRE3D preview")
    camera = bpy.data.objects.new("FIRE3D preview", camera_data)
    scene.collection.objects.link(camera)
    direction = Vector((1.0, -1.2, 1.0)).normalized()
    camera.location = Vector(centre) + direction * radius / math.sin(camera_data.angle / 2) * 1.1
    camera.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    camera_data.clip_end = radius * 10
    previous_camera = scene.camera
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "TEXTURE"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 480, 360, 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(Path(path).absolute())
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        scene.camera = previous_camera
        bpy.data.objects.remove(camera)
        bpy.data.cameras.remove(camera_data)


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    extension = enable_extension()
    configure(extension, args)
    jobs = sys.modules[f"{extension.__name__}.fire3d_blender.jobs"]
    scene = bpy.context.scene
    try:
        if args.scene:
            result = bpy.ops.fire3d.import_scene(directory=os.path.abspath(args.scene))
        else:
            result = bpy.ops.fire3d.reconstruct_scene(clip=os.path.abspath(args.input))
    except RuntimeError as exc:  # the operator's ERROR report: the backend's message
        print(f"FIRE3D failed: {str(exc).removeprefix('Error: ').strip()}", file=sys.stderr)
        return 1
    finally:
        jobs.stop_backend()
    if result != {"FINISHED"}:
        print(f"FIRE3D failed: {scene.fire3d.error or scene.fire3d.stage}", file=sys.stderr)
        return 1
    collection = [c for c in scene.collection.children if c.name.startswith("FIRE3D ")][-1]
    Path(args.output).absolute().parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.output))
    if args.preview:
        render_preview(collection, args.preview)
    print(f"FIRE3D: {scene.fire3d.last_objects} objects from {scene.fire3d.last_scene} saved to {args.output}")
    return 0


if __name__ == "__main__":
    _argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    sys.exit(main(_argv))
