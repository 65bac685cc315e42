"""Import speed benchmark: a scene of 16 objects (20k faces each) with 1024² textures.

    build/venv-blender/bin/python scripts/bench_import.py [--scene DIR] [--objects 16] [--texture 1024]

Without ``--scene`` the scene folder is generated first in the backend environment
(tests/blender/backend_helpers.py make-scene --detailed). Prints the best of ``--repeat``
imports (the same code path as a live job and fire3d.import_scene), and the time Blender
then takes to decode every packed texture (it does so lazily, at first display or render).
Target: 16 objects with 1024² textures in ≤ 3 s. CPU time is printed too: on a machine shared
with other work the wall-clock figure mostly measures the wait for a core.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, help="an existing scene folder (default: generate one)")
    parser.add_argument("--objects", type=int, default=16)
    parser.add_argument("--texture", type=int, default=1024)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(ROOT / "build" / "blender-user"))

    scene_dir = args.scene
    if scene_dir is None:
        scene_dir = Path(tempfile.mkdtemp(prefix="fire3d-bench-")) / "scene"
        subprocess.run([str(ROOT / "build/venv-backend/bin/python"), str(ROOT / "tests/blender/backend_helpers.py"),
                        "make-scene", str(scene_dir), "--objects", str(args.objects), "--texture",
                        str(args.texture), "--detailed"], check=True)
    import bpy

    sys.path.insert(0, str(ROOT / "fire3d_blender"))
    import batch  # enables this repository's extension under a fixed module name

    extension = batch.enable_extension()
    importer = sys.modules[f"{extension.__name__}.fire3d_blender.importer"]

    times, cpu_times = [], []
    for _ in range(args.repeat):
        start, cpu_start = time.perf_counter(), time.process_time()
        scene_import, manifest = importer.import_scene_folder(bpy.context.scene, scene_dir)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
        objects = len(manifest.objects)
        faces = sum(len(obj.data.polygons) for obj in scene_import.objects.values())
        images = [block for block in scene_import.created if isinstance(block, bpy.types.Image)]
        start = time.perf_counter()
        sizes = {tuple(image.size) for image in images}  # forces the decode of every packed image
        decode_s = time.perf_counter() - start
        scene_import.discard()
    print(f"import: {objects - 1} objects + background, {faces} faces, {len(images)} textures {sorted(sizes)}"
          f": best {min(times):.2f} s of {args.repeat} (all: {', '.join(f'{t:.2f}' for t in times)}); "
          f"CPU time best {min(cpu_times):.2f} s; texture decode afterwards {decode_s:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
