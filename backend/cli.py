"""``python -m backend <command> ...``: one subcommand per stage.

Each command lives beside its stage in a module with ``add_arguments(parser)`` and
``run(args) -> int``. Modules keep heavy imports (open3d, torch) inside ``run`` so that
``--help`` stays fast. Exit codes: 0 done, 2 a problem the user can fix (the message says
which file and what to do), 130 Ctrl-C, 128 + N for signal N (SIGTERM, SIGHUP); no partial
output is left behind in any of those cases.
"""

import argparse
import importlib
import sys

from backend.errors import Cancelled, Fire3DError

COMMANDS = {
    "capture": ("backend.capture.cli", "read any supported capture and write a capture v1 folder"),
    "perceive": ("backend.perception.cli", "find the objects of a capture and write a scene folder"),
    "reconstruct": ("backend.reconstruction.cli", "reconstruct a capture into a complete scene folder"),
    "export": ("backend.export.cli", "write a scene folder in another format (USD with physics)"),
    "batch": ("backend.batch_cli", "reconstruct many clips, in worker processes or on a Ray cluster"),
    "config": ("backend.config_cli", "print the default (or a resolved) configuration, or its schema"),
    "eval": ("backend.eval.cli", "benchmarks against ground truth"),
    "train": ("backend.learned.train", "train a network of the learned engine on generated dev-split rooms"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m backend",
                                     description="FIRE3D backend: one subcommand per stage of the pipeline.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from backend.job import stopped_by

    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except Cancelled as exc:  # by the server's cancel, or by a signal a library swallowed (see stop_on_signals)
        print(f"cancelled: {exc}", file=sys.stderr)
        return 128 + (exc.signum or 2)
    except Fire3DError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BaseException as exc:  # SIGTERM / SIGHUP (perhaps wrapped by an extension module), or Ctrl-C
        stop = stopped_by(exc)
        if stop is not None:
            print(f"cancelled: {stop}", file=sys.stderr)
            return 128 + stop.signum
        if isinstance(exc, KeyboardInterrupt):
            print("cancelled: interrupted; no output was written", file=sys.stderr)
            return 130
        raise
