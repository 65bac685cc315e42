"""``python -m backend reconstruct INPUT -o OUT``: any supported capture in, scene folder out."""

import argparse
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="capture folder (any supported format)")
    p.add_argument("-o", "--output", required=True, help="scene folder to write (replaced only when complete)")
    p.add_argument("--engine", choices=("auto", "geometric", "learned"), default="auto",
                   help="auto: learned when a checkpoint is configured, else geometric")
    p.add_argument("--checkpoint", help="learned engine checkpoint folder (config JSON + safetensors)")
    p.add_argument("--gt-perception", action="store_true",
                   help="benchmark captures: use ground-truth instances instead of perception")
    p.add_argument("--texture-size", type=int, choices=(512, 1024, 2048), default=1024)
    p.add_argument("--max-faces", type=int, default=5000, help="face budget per object")
    p.add_argument("--resolution", type=int, default=64, help="voxel samples along each object's longest side")
    p.add_argument("--max-frames", type=int, default=60, help="frames used, spread evenly (0 = all)")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame first")
    p.add_argument("--resize", type=int, help="resample frames to this width")
    p.add_argument("--uv", choices=("box", "xatlas"), default="box", help="UV unwrapper")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--no-settle", action="store_true", help="skip the settle pass")
    p.add_argument("--no-scene-glb", action="store_true", help="do not write the assembled scene.glb")
    p.add_argument("--preview", help="also ray-cast the result into this PNG")


class TerminalProgress:
    """One self-overwriting line on a terminal; plain lines when output is redirected."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.tty = stream.isatty()
        self.start = time.perf_counter()
        self.last = ""

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        width = 30
        filled = int(round(fraction * width))
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}% "
                f"{time.perf_counter() - self.start:6.1f}s {stage}: {message}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(len(self.last)))
            self.last = line[:120]
        elif line != self.last:
            self.stream.write(line + "\n")
            self.last = line
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run(args: argparse.Namespace) -> int:
    from backend.pipeline import ReconstructOptions, reconstruct_scene

    options = ReconstructOptions.from_dict(dict(
        engine=args.engine, checkpoint=args.checkpoint, gt_perception=args.gt_perception,
        texture_size=args.texture_size, max_faces=args.max_faces, resolution=args.resolution,
        max_frames=args.max_frames or None, stride=args.stride, resize=args.resize, uv_method=args.uv,
        device=args.device, settle=not args.no_settle, scene_glb=not args.no_scene_glb))
    bar = TerminalProgress()
    objects = []
    try:
        scene_json = reconstruct_scene(args.input, args.output, options, progress=bar, on_object=objects.append)
    finally:
        bar.close()
    n = sum(1 for o in objects if o.get("kind") == "object")
    print(f"wrote {scene_json.parent}: {n} objects + background ({time.perf_counter() - bar.start:.1f} s)")
    if args.preview:
        from backend.export.preview import render_preview

        print(f"preview: {render_preview(scene_json.parent, args.preview)}")
    return 0
