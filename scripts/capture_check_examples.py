"""A good and a bad capture of the same benchmark room, and the capture check's report on each.

    build/venv-backend/bin/python scripts/capture_check_examples.py [-o out/capture_check]

The good one is the benchmark walk (``backend.eval.synth``, tier sparse, seed 0, 320x240, 60 frames). The
bad one is filmed in the same room the way people get it wrong: standing in one place and turning 100
degrees, every third frame motion-blurred, every fourth frame's depth lost on the left 60% of the image
(a window, say). Both are checked with ``python -m backend capture CAPTURE --check -o DIR``; the reports and
pictures land in ``OUT/good_check`` and ``OUT/bad_check``.
"""

import argparse
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def bad_capture(out: Path, width: int = 320, height: int = 240, n_frames: int = 40) -> None:
    from backend.capture.types import Capture, Frame
    from backend.capture.writer import write_capture
    from backend.eval.synth.cameras import intrinsics
    from backend.eval.synth.render_raycast import RaycastRenderer
    from backend.eval.synth.scene import build_scene
    from backend.geometry import look_at

    scene = build_scene("sparse", 0, None)
    caster = RaycastRenderer(scene)
    K = intrinsics(width, height, 65.0)
    half = np.array(scene.room.size) / 2  # the floor is centred on the origin
    eye = np.array([-half[0] + 0.6, -half[1] + 0.6, 1.5])  # near a corner
    yaw = np.radians(np.linspace(0, 100, n_frames))
    frames = []
    for i, a in enumerate(yaw):
        T = look_at(eye, eye + [np.cos(a), np.sin(a), -0.5])
        r = caster.render(K, T, width, height)
        rgb, depth = r.rgb, r.depth.copy()
        if i % 3 == 1:
            kernel = np.zeros((1, 15), np.float32)
            kernel[0] = 1 / 15
            rgb = cv2.filter2D(rgb, -1, kernel)  # sideways motion blur
        if i % 4 == 2:
            depth[:, : int(0.6 * width)] = 0
        frames.append(Frame(rgb=rgb, depth=depth, K=K.copy(), T_world_cam=T, name=f"bad frame {i}"))
    write_capture(Capture(frames=frames, up=np.array([0.0, 0.0, 1.0]), source="bad capture"), out)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default=str(ROOT / "out" / "capture_check"))
    args = p.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    from backend.eval.synth import generate_scene

    if not (out / "good" / "capture.json").is_file():
        generate_scene("sparse", 0, out / "good")
    if not (out / "bad" / "capture.json").is_file():
        bad_capture(out / "bad")
    for name in ("good", "bad"):
        print(f"== {name}", flush=True)
        subprocess.run([sys.executable, "-m", "backend", "capture", str(out / name), "--check", "--overwrite",
                        "-o", str(out / f"{name}_check")], cwd=ROOT, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
