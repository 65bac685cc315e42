"""``python -m backend capture INPUT -o DIR``: any supported capture in, capture v1 folder out."""

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.usage = "%(prog)s INPUT -o OUTPUT [--overwrite] [settings...]"
    p.add_argument("input", help="capture folder, video or image folder")
    p.add_argument("-o", "--output", required=True,
                   help="capture v1 folder to write: new or empty (or a previous capture folder with --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace a previous FIRE3D capture folder at --output")
    config.add_arguments(p, sections=("capture",), top_level=False)


RGB_ONLY_MESSAGE = (
    "{source}: {n} keyframes read and validated, but this is an RGB-only capture (no depth or no camera poses), "
    "and estimating poses and depth for RGB-only captures is not available yet. Nothing was written. "
    "Record with an RGB-D app (e.g. Stray Scanner) or give a posed RGB-D format."
)


def run(args: argparse.Namespace) -> int:
    import logging
    import time

    from backend import config
    from backend.capture import read_capture
    from backend.capture.writer import write_capture
    from backend.errors import Fire3DError
    from backend.job import CancelToken, stop_on_signals
    from backend.output import output_folder

    log = logging.getLogger("backend.capture")
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("warning: %(message)s"))
        log.addHandler(handler)
    t0 = time.perf_counter()
    settings = config.from_arguments(args)
    token = CancelToken()
    with stop_on_signals(token), output_folder(args.output, "capture", overwrite=args.overwrite,
                                               inputs=[args.input]) as tmp:
        capture = read_capture(args.input, settings.capture)
        if not (capture.has_depth and capture.has_poses):
            raise Fire3DError(RGB_ONLY_MESSAGE.format(source=capture.source, n=len(capture.frames)),
                              code="unsupported")
        t1 = time.perf_counter()
        write_capture(capture, tmp)
    t2 = time.perf_counter()
    print(f"wrote {args.output}: {len(capture.frames)} frames from {capture.source_format} "
          f"(read {t1 - t0:.2f} s, write {t2 - t1:.2f} s)")
    return 0
