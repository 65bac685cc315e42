"""``python -m backend capture INPUT -o DIR``: any supported capture in, capture v1 folder out."""

import argparse


def parse_size(text: str) -> tuple[int, int] | int:
    try:
        if "x" in text:
            w, h = text.lower().split("x")
            return int(w), int(h)
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resize takes WIDTH or WIDTHxHEIGHT, got {text!r}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="capture folder, video or image folder")
    p.add_argument("-o", "--output", required=True, help="capture v1 folder to write")
    p.add_argument("--format", help="force a reader instead of detecting the format")
    p.add_argument("--max-frames", type=int, help="keep at most this many frames, spread evenly")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.add_argument("--resize", type=parse_size, help="WIDTH (keeps aspect) or WIDTHxHEIGHT")
    p.add_argument("--depth-min", type=float, default=0.0, help="drop depth nearer than this (m)")
    p.add_argument("--depth-max", type=float, help="drop depth farther than this (m)")
    p.add_argument("--depth-scale", type=float, help="stored depth value per metre (overrides the format's)")
    p.add_argument("--min-confidence", type=int, default=2,
                   help="drop depth whose confidence map value is below this (Stray/ARKit: 0 low, 1 medium, 2 high)")
    p.add_argument("--no-level", action="store_true", help="do not level a capture whose up is unknown")


def options_from_args(args: argparse.Namespace):
    """Build CaptureOptions from the capture arguments (shared by commands that read captures)."""
    from backend.capture.types import CaptureOptions

    return CaptureOptions(format=args.format, max_frames=args.max_frames, stride=args.stride,
                          resize=args.resize, depth_min=args.depth_min, depth_max=args.depth_max,
                          depth_scale=args.depth_scale, min_confidence=args.min_confidence)


RGB_ONLY_MESSAGE = (
    "{source}: {n} keyframes read and validated, but this is an RGB-only capture (no depth or no camera poses), "
    "and estimating poses and depth for RGB-only captures is not available yet. Nothing was written. "
    "Record with an RGB-D app (e.g. Stray Scanner) or give a posed RGB-D format."
)


def run(args: argparse.Namespace) -> int:
    import logging
    import time

    from backend.capture import read_capture
    from backend.capture.writer import write_capture
    from backend.errors import Fire3DError

    log = logging.getLogger("backend.capture")
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("warning: %(message)s"))
        log.addHandler(handler)
    t0 = time.perf_counter()
    options = options_from_args(args)
    capture = read_capture(args.input, options, level=not args.no_level)
    if not (capture.has_depth and capture.has_poses):
        raise Fire3DError(RGB_ONLY_MESSAGE.format(source=capture.source, n=len(capture.frames)), code="unsupported")
    t1 = time.perf_counter()
    write_capture(capture, args.output)
    t2 = time.perf_counter()
    print(f"wrote {args.output}: {len(capture.frames)} frames from {capture.source_format} "
          f"(read {t1 - t0:.2f} s, write {t2 - t1:.2f} s)")
    return 0
