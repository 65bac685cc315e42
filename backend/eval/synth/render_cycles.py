"""Photoreal colour with Blender Cycles, run as a subprocess in the Blender environment.

Only colour comes from Cycles; depth and instance ids of a Cycles capture still come from
the raycaster (same meshes, same cameras), so they stay exact. Cycles runs on the CPU with
few samples, denoised with OpenImageDenoise when the ``bpy`` build has it (the PyPI 5.0.1 wheel
does) and left noisy otherwise.
"""

import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from backend.capture import image_io
from backend.errors import Fire3DError
from backend.eval.synth.scene import Scene

REPO = Path(__file__).resolve().parents[3]
SCRIPT = Path(__file__).with_name("cycles_script.py")


def blender_python() -> Path:
    """The Blender environment's Python (override with FIRE3D_BLENDER_PYTHON)."""
    path = Path(os.environ.get("FIRE3D_BLENDER_PYTHON", REPO / "build" / "venv-blender" / "bin" / "python"))
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: the Cycles renderer needs the Blender environment. "
                          "Run the setup step, or use --renderer raycast.")
    return path


def render_cycles(scene: Scene, K: np.ndarray, poses: list[np.ndarray], width: int, height: int,
                  samples: int = 16, threads: int = 2, denoise: bool = True) -> list[np.ndarray]:
    """(H, W, 3) uint8 sRGB Cycles renders, one per camera pose."""
    meshes, arrays = [], {}
    parts: list[tuple[str, trimesh.Trimesh, np.ndarray, dict]] = [
        (name, slab, np.eye(4), scene.room.material_of(name).to_json())
        for name, slab in scene.room.structure().items()]
    parts += [(obj.id, trimesh.util.concatenate(obj.parts), obj.pose, obj.material.to_json()) for obj in scene.objects]
    for i, (name, mesh, matrix, material) in enumerate(parts):
        arrays[f"v{i}"], arrays[f"f{i}"] = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        meshes.append({"name": name, "matrix": np.asarray(matrix).tolist(), "material": material})
    spec = {"width": width, "height": height, "K": np.asarray(K).tolist(),
            "T_world_cam": [np.asarray(T).tolist() for T in poses], "samples": samples,
            "threads": threads, "denoise": denoise,
            "light": np.asarray(scene.light).tolist(), "light_power_w": 12.0 * float(np.prod(scene.room.size)),
            "exposure": 0.0, "meshes": meshes}
    env = dict(os.environ)
    env.setdefault("BLENDER_USER_RESOURCES", str(REPO / "build" / "blender-user"))
    with tempfile.TemporaryDirectory(prefix="fire3d-cycles-") as tmp:
        tmp = Path(tmp)
        (tmp / "scene.json").write_text(json.dumps(spec))
        np.savez(tmp / "meshes.npz", **arrays)
        result = subprocess.run([str(blender_python()), str(SCRIPT), str(tmp)], env=env,
                                capture_output=True, text=True)
        if result.returncode != 0:
            tail = (result.stderr or result.stdout)[-2000:]
            raise Fire3DError(f"Blender Cycles rendering failed (exit {result.returncode}):\n{tail}", code="internal")
        return [image_io.read_rgb(tmp / "rgb" / f"{i:06d}.png") for i in range(len(poses))]
