"""``python -m backend <command> ...``: one subcommand per stage.

Each command lives beside its stage in a module with ``add_arguments(parser)`` and
``run(args) -> int``. Modules keep heavy imports (open3d, torch) inside ``run`` so that
``--help`` stays fast.
"""

import argparse
import importlib
import sys

from backend.errors import Cancelled, Fire3DError

COMMANDS = {
    "capture": ("backend.capture.cli", "read any supported capture and write a capture v1 folder"),
    "perceive": ("backend.perception.cli", "find the objects of a capture and write a scene folder"),
    "reconstruct": ("backend.reconstruction.cli", "reconstruct a capture into a complete scene folder"),
    "eval": ("backend.eval.cli", "benchmarks against ground truth"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m backend",
                                     description="FIRE3D backend: one subcommand per stage of the pipeline.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # stage not built yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except Cancelled as exc:
        print(f"cancelled: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("cancelled: interrupted; no output was written", file=sys.stderr)
        return 130
    except Fire3DError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
