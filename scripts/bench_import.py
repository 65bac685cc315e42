"""Import speed benchmark: a scene of 16 objects (20k faces each) with 1024² textures.

    build/venv-blender/bin/python scripts/bench_import.py [--scene DIR] [--objects 16] [--texture 1024]
    build/venv-blender/bin/python scripts/bench_import.py --scaling 100,300,1000 --texture 16 --simple

Without ``--scene`` the scene folder is generated first in the backend environment
(tests/blender/backend_helpers.py make-scene --detailed). Prints the best of ``--repeat``
imports (the same code path as a live job and fire3d.import_scene), and the time Blender
then takes to decode every packed texture (it does so lazily, at first display or render).
Target: 16 objects with 1024² textures in ≤ 3 s. ``--scaling`` imports scenes of several sizes
(simple boxes: ``--simple``) and prints the time per object, which must stay flat: 1,000 objects in
≤ 30 s (scene_format.MAX_OBJECTS caps a scene). CPU time is printed too: on a machine shared with
other work the wall-clock figure mostly measures the wait for a core.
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
    parser.add_argument("--simple", action="store_true", help="small boxes instead of 20k-face objects")
    parser.add_argument("--scaling", help="comma-separated object counts: time one import of each")
    args = parser.parse_args()
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(ROOT / "build" / "blender-user"))

    def make_scene(n_objects: int) -> Path:
        folder = Path(tempfile.mkdtemp(prefix="fire3d-bench-")) / "scene"
        subprocess.run([str(ROOT / "build/venv-backend/bin/python"), str(ROOT / "tests/blender/backend_helpers.py"),
                        "make-scene", str(folder), "--objects", str(n_objects), "--texture", str(args.texture),
                        *([] if args.simple else ["--detailed"])], check=True)
        return folder

    import bpy

    sys.path.insert(0, str(ROOT / "fire3d_blender"))
    import batch  # enables this repository's extension under a fixed module name

    extension = batch.enable_extension()
    importer = sys.modules[f"{extension.__name__}.fire3d_blender.importer"]

    if args.scaling:
        for n_objects in [int(n) for n in args.scaling.split(",")]:
            folder = make_scene(n_objects)
            start, cpu_start = time.perf_counter(), time.process_time()
            scene_import, manifest = importer.import_scene_folder(bpy.context.scene, folder)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
            scene_import.discard()
            n = len(manifest.objects)
            print(f"import scaling: {n} objects in {wall:.2f} s (CPU {cpu:.2f} s): {1000 * wall / n:.1f} ms per "
                  f"object (CPU {1000 * cpu / n:.1f})")
        return 0

    scene_dir = args.scene or make_scene(args.objects)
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
