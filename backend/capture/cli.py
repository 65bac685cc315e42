"""``python -m backend capture INPUT -o DIR``: any supported capture in, capture v1 folder out.

``--check`` reports on the capture's quality instead (backend.capture.check): the findings are printed and,
with ``-o DIR``, written as ``capture_check.json`` and ``capture_check.png``.
"""

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.usage = "%(prog)s INPUT (-o OUTPUT | --check [-o OUTPUT]) [--overwrite] [settings...]"
    p.add_argument("input", help="capture folder, video or image folder")
    p.add_argument("-o", "--output",
                   help="capture v1 folder to write: new or empty (or a previous capture folder with --overwrite); "
                        "with --check, the folder for capture_check.json and capture_check.png")
    p.add_argument("--overwrite", action="store_true", help="replace a previous FIRE3D output at --output")
    p.add_argument("--check", action="store_true",
                   help="check the capture's quality (blur, exposure, depth, confidence, parallax, floor seen) and "
                        "say what to fix, instead of writing it")
    config.add_arguments(p, sections=("capture",), top_level=False)


def run(args: argparse.Namespace) -> int:
    import logging
    import time

    from backend import config
    from backend.capture import read_capture
    from backend.capture.writer import write_capture
    from backend.errors import Fire3DError
    from backend.job import CancelToken, Job, stop_on_signals
    from backend.output import output_folder

    log = logging.getLogger("backend.capture")
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("warning: %(message)s"))
        log.addHandler(handler)
    t0 = time.perf_counter()
    settings = config.from_arguments(args)
    if args.check:
        return _run_check(args, settings)
    if not args.output:
        raise Fire3DError("capture needs -o OUTPUT (the capture v1 folder to write), or --check to report on "
                          "the capture's quality.")
    token = CancelToken()
    with stop_on_signals(token), output_folder(args.output, "capture", overwrite=args.overwrite,
                                               inputs=[args.input], token=token) as tmp:
        capture = read_capture(args.input, settings.capture, Job(token=token))
        t1 = time.perf_counter()
        write_capture(capture, tmp)
    t2 = time.perf_counter()
    estimated = ""
    if capture.estimated is not None:
        e = capture.estimated
        estimated = (f"; poses and depth estimated: {e['registered']} of {e['keyframes']} keyframes registered, "
                     f"scale from {e['scale']['source']} (x{e['scale']['factor']:.3g})")
    print(f"wrote {args.output}: {len(capture.frames)} frames from {capture.source_format} "
          f"(read {t1 - t0:.2f} s, write {t2 - t1:.2f} s){estimated}")
    return 0


def _run_check(args, settings) -> int:
    from dataclasses import replace

    from backend.capture import read_capture
    from backend.capture.check import check_capture, write_check
    from backend.job import CancelToken, Job, stop_on_signals
    from backend.output import check_output_target, output_folder

    if args.output:
        check_output_target(args.output, "check", overwrite=args.overwrite, inputs=[args.input])  # before reading
    # The check is quick and comes before any long step: RGB-only frames are checked as read, not estimated.
    frames_as_read = replace(settings.capture, estimate=replace(settings.capture.estimate, enabled=False))
    token = CancelToken()
    with stop_on_signals(token):
        capture = read_capture(args.input, frames_as_read, Job(token=token))
        check = check_capture(capture)
        print(f"{capture.source}: {len(capture.frames)} frames from {capture.source_format}"
              + (f", camera travel {check.camera_travel_m:.2f} m, turn {check.camera_turn_deg:.0f} deg"
                 if check.camera_travel_m is not None else "")
              + (f", floor seen {100 * check.floor_seen_share:.0f}%" if check.floor_seen_share is not None else ""))
        for finding in check.findings:
            print(finding.sentence())
        if not check.findings:
            print("No problems found: the capture looks good to reconstruct.")
        if args.output:
            with output_folder(args.output, "check", overwrite=args.overwrite, inputs=[args.input],
                               token=token) as tmp:
                write_check(capture, check, tmp)
            print(f"wrote {args.output}/capture_check.json and capture_check.png")
    return 0
