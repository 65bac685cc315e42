"""``python -m backend reconstruct INPUT -o OUT``: any supported capture in, scene folder out."""

import argparse
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.usage = "%(prog)s INPUT -o OUTPUT [--overwrite] [settings...]"
    p.add_argument("input", help="capture folder (any supported format)")
    p.add_argument("-o", "--output", required=True,
                   help="scene folder to write: new or empty (or a previous scene folder with --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace a previous FIRE3D scene folder at --output")
    p.add_argument("--gt-perception", action="store_true",
                   help="benchmark captures: ground-truth instances instead of perception "
                        "(the same as --perception.engine ground_truth)")
    p.add_argument("--preview", help="also ray-cast the result into this PNG")
    config.add_arguments(p)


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

    def findings(self, report: dict) -> None:
        """The capture check's findings, each on its own line, between progress updates."""
        for finding in report.get("findings", []):
            self.stream.write(("\n" if self.tty else "") + f"capture check {finding['severity']}: "
                              f"{finding['message']} {finding['advice']}\n")
        self.last = ""

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run(args: argparse.Namespace) -> int:
    from backend import config
    from backend.job import CancelToken, Job, stop_on_signals
    from backend.pipeline import run_reconstruction

    settings = config.from_arguments(args, {"perception": {"engine": "ground_truth"}} if args.gt_perception else None)
    bar = TerminalProgress()
    objects = []
    token = CancelToken()
    try:
        with stop_on_signals(token):
            job = Job(bar, token, lambda entry, files: objects.append(entry),
                      on_check=lambda report, picture, waiting: bar.findings(report))
            scene_json = run_reconstruction(args.input, args.output, settings, job, overwrite=args.overwrite)
    finally:
        bar.close()
    n = sum(1 for o in objects if o.get("kind") == "object")
    print(f"wrote {scene_json.parent}: {n} objects + background ({time.perf_counter() - bar.start:.1f} s)")
    if args.preview:
        from backend.export.preview import render_preview

        print(f"preview: {render_preview(scene_json.parent, args.preview)}")
    return 0
