"""Headless FIRE3D: reconstruct clips (or import scene folders) and save .blend files.

    blender -b -P fire3d_blender/batch.py -- --input CLIP --output scene.blend [options]
    blender -b -P fire3d_blender/batch.py -- --input A.mp4 B.mp4 ... --output FOLDER [options]
    python fire3d_blender/batch.py -- --input CLIP --output scene.blend [options]   (pip ``bpy``)

Each .blend starts from an empty scene (or from ``--base FILE.blend``), so it holds only what
the base file had, the reconstruction, and a camera and a sun light this script adds when the
base has none. Options: --engine, --device, --checkpoint, --texture-size, --max-faces,
--job-folder, --backend-python, --timeout, --base, --preview out.png (a small Workbench render;
with several inputs, a folder), --rest-check FRAMES (simulate that many frames after import and print
how many rigid bodies stayed within 2 cm; the .blend is saved at its start frame) with --rest-report
FILE.json (each object's largest movement in metres, per input), and --scene FOLDER... instead of
--input to import existing scene folders. With several inputs, --output is a folder that receives
<clip name>.blend each; one clip failing does not stop the others. Exits 0 when every clip succeeded, 1 with the
backend's message on stderr when one failed, 2 on bad arguments.

This file runs as a script, not as part of a package. It uses the FIRE3D extension already
enabled in Blender when there is one, and otherwise enables the extension it belongs to
(the folder above this file, whatever that folder is called) under the module name
``fire3d_local``, so the extension's relative imports work.
"""

import argparse
import atexit
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import bpy

ALIAS = "fire3d_local"
REST_LIMIT_M = 0.02  # "stays put": what a rigid body may move under --rest-check


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="batch.py", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", nargs="+", help="clips: videos, image folders or RGB-D capture folders")
    source.add_argument("--scene", nargs="+", help="existing FIRE3D scene folders to import instead")
    parser.add_argument("--output", required=True,
                        help=".blend file to write; with several inputs, a folder for one .blend per clip")
    parser.add_argument("--base", help=".blend file each result starts from (default: an empty scene)")
    parser.add_argument("--engine", choices=("auto", "geometric", "learned"))
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--checkpoint", help="checkpoint folder of the learned engine")
    parser.add_argument("--texture-size", choices=("512", "1024", "2048"))
    parser.add_argument("--max-faces", type=int)
    parser.add_argument("--job-folder", help="where the scene folder is written")
    parser.add_argument("--backend-python", help="interpreter of the backend environment")
    parser.add_argument("--timeout", type=int, help="seconds without an answer before the backend counts as hung")
    parser.add_argument("--preview", help="also render a small preview PNG here")
    parser.add_argument("--rest-check", type=int, metavar="FRAMES",
                        help="simulate this many frames after import and report which rigid bodies moved 2 cm or more")
    parser.add_argument("--rest-report", metavar="FILE.json",
                        help="with --rest-check: write each object's largest movement (metres) per input here")
    args = parser.parse_args(argv)
    if args.rest_report and not args.rest_check:
        parser.error("--rest-report needs --rest-check FRAMES")
    if args.rest_check is not None and args.rest_check < 1:
        parser.error("--rest-check takes a number of frames, at least 1")
    return args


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


def start_scene(base: str | None) -> None:
    """An empty scene, or the base file: never Blender's default cube, camera and light."""
    if base:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(base))
    else:
        bpy.ops.wm.read_homefile(use_empty=True)


def frame_collection(collection: bpy.types.Collection) -> tuple:
    """Centre and radius of the bounding sphere of the collection's meshes, in world space."""
    import numpy as np
    from mathutils import Vector

    corners = np.array(
        [obj.matrix_world @ Vector(corner) for obj in collection.all_objects if obj.type == "MESH"
         for corner in obj.bound_box]
    )
    low, high = corners.min(axis=0), corners.max(axis=0)
    return Vector((low + high) / 2), max(float(np.linalg.norm(high - low)) / 2, 0.5)


def add_camera_and_light(scene: bpy.types.Scene, collection: bpy.types.Collection) -> None:
    """A camera framing the reconstruction and a sun, unless the scene already has its own."""
    from mathutils import Vector

    if scene.camera is None:
        centre, radius = frame_collection(collection)
        camera_data = bpy.data.cameras.new("FIRE3D camera")
        camera = bpy.data.objects.new("FIRE3D camera", camera_data)
        scene.collection.objects.link(camera)
        direction = Vector((1.0, -1.2, 1.0)).normalized()
        camera.location = centre + direction * radius / math.sin(camera_data.angle / 2) * 1.1
        camera.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
        camera_data.clip_end = radius * 10
        scene.camera = camera
    if not any(obj.type == "LIGHT" for obj in scene.objects):
        sun_data = bpy.data.lights.new("FIRE3D sun", type="SUN")
        sun_data.energy = 3.0
        sun = bpy.data.objects.new("FIRE3D sun", sun_data)
        sun.rotation_euler = (math.radians(40), 0.0, math.radians(30))
        scene.collection.objects.link(sun)


def render_preview(path: str) -> None:
    """A 480×360 Workbench render (works headless, no GPU) through the scene camera."""
    scene = bpy.context.scene
    render = scene.render
    saved = (render.engine, render.resolution_x, render.resolution_y, render.resolution_percentage,
             render.filepath, scene.display.shading.color_type)
    render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "TEXTURE"
    render.resolution_x, render.resolution_y, render.resolution_percentage = 480, 360, 100
    render.image_settings.file_format = "PNG"
    render.filepath = str(Path(path).absolute())
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        (render.engine, render.resolution_x, render.resolution_y, render.resolution_percentage,
         render.filepath, scene.display.shading.color_type) = saved


def check_rest(extension, scene: bpy.types.Scene, collection: bpy.types.Collection, frames: int) -> dict[str, float]:
    """Simulate ``frames`` frames; print how many of the imported rigid bodies stayed within 2 cm."""
    physics = sys.modules[f"{extension.__name__}.fire3d_blender.physics"]
    objects = [obj for obj in collection.all_objects if obj.get("fire3d_kind") == "object" and obj.rigid_body]
    if scene.rigidbody_world is None or not objects:
        print("FIRE3D rest check: no rigid bodies to simulate")
        return {}
    moved = physics.rest_check(scene, objects, frames)
    still = sum(distance < REST_LIMIT_M for distance in moved.values())
    movers = sorted(((d, name) for name, d in moved.items() if d >= REST_LIMIT_M), reverse=True)
    print(f"FIRE3D rest check: {still} of {len(moved)} rigid bodies moved < {REST_LIMIT_M * 100:.0f} cm over "
          f"{frames} frames" + ("; moved: " + ", ".join(f"{n} {d * 100:.1f} cm" for d, n in movers) if movers else ""))
    return moved


def run_one(extension, source: str, is_scene: bool, blend: Path, preview: Path | None, base: str | None,
            rest_frames: int | None = None) -> tuple[str | None, dict[str, float] | None]:
    """Reconstruct (or import) one clip into a fresh scene and save it: (the error message or None,
    with ``rest_frames`` each object's movement under simulation)."""
    start_scene(base)
    scene = bpy.context.scene
    try:
        if is_scene:
            result = bpy.ops.fire3d.import_scene(directory=os.path.abspath(source))
        else:
            result = bpy.ops.fire3d.reconstruct_scene(clip=os.path.abspath(source))
    except RuntimeError as exc:  # the operator's ERROR report: the backend's message
        return str(exc).removeprefix("Error: ").strip(), None
    if result != {"FINISHED"}:
        return scene.fire3d.error or scene.fire3d.stage or "the job did not finish", None
    collection = [c for c in scene.collection.children if c.name.startswith("FIRE3D ")][-1]
    add_camera_and_light(scene, collection)
    moved = check_rest(extension, scene, collection, rest_frames) if rest_frames else None
    blend.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    if preview is not None:
        render_preview(str(preview))
    print(f"FIRE3D: {scene.fire3d.last_objects} objects from {scene.fire3d.last_scene} saved to {blend}")
    return None, moved


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    sources, is_scene = (args.scene, True) if args.scene else (args.input, False)
    output = Path(args.output).absolute()
    several = len(sources) > 1
    if several and output.suffix == ".blend":
        print(f"FIRE3D: --output {args.output} must be a folder when several clips are given", file=sys.stderr)
        return 2
    if args.base and not Path(args.base).is_file():
        print(f"FIRE3D: --base {args.base} does not exist: give an existing .blend file", file=sys.stderr)
        return 2
    extension = enable_extension()
    configure(extension, args)
    jobs = sys.modules[f"{extension.__name__}.fire3d_blender.jobs"]
    failed, rest = [], {}
    try:
        for source in sources:
            name = Path(source.rstrip("/\\")).stem or "scene"
            blend = output / f"{name}.blend" if several else output
            preview = None
            if args.preview:
                preview = Path(args.preview).absolute() / f"{name}.png" if several else Path(args.preview).absolute()
            error, moved = run_one(extension, source, is_scene, blend, preview, args.base, args.rest_check)
            if error is not None:
                print(f"FIRE3D failed on {source}: {error}", file=sys.stderr)
                failed.append(source)
            elif moved is not None:
                rest[source] = moved
    finally:
        jobs.stop_backend()
    if args.rest_report:
        Path(args.rest_report).write_text(json.dumps({"frames": args.rest_check, "limit_m": REST_LIMIT_M,
                                                      "moved_m": rest}, indent=1))
    if several:
        print(f"FIRE3D: {len(sources) - len(failed)} of {len(sources)} clips saved to {output}"
              + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    _argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    sys.exit(main(_argv))
