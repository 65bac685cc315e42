"""``python -m backend eval <what> ...``: one benchmark per subcommand.

Each benchmark module has ``add_arguments(parser)`` and ``run(args) -> int``, like the stage
commands; add an entry to ``BENCHMARKS`` to register another.
"""

import argparse
import importlib

BENCHMARKS = {
    "capture": ("backend.eval.capture_speed", "seconds to read and fuse a capture, ours vs plain Open3D"),
    "perception": ("backend.eval.perception", "boxes (AP25/AP50), pixel mIoU and speed, ours vs a DBSCAN baseline"),
    "reconstruction": ("backend.eval.reconstruction",
                       "Chamfer, F1, normal consistency, PSNR and seconds per stage against GT meshes"),
    "speed": ("backend.eval.speed", "seconds, CPU seconds and peak memory per stage on the demo room, a 4- and a "
              "40-object room and a real capture, ours vs the plain Open3D pipeline"),
    "rest": ("backend.eval.rest", "reconstruct benchmark rooms, simulate them in Blender: share of rigid bodies "
                                  "that move < 2 cm"),
    "rgb": ("backend.eval.rgb", "poses, metric depth and scale estimated from RGB only: registered share, ATE, "
                                "scale error, AbsRel, completeness, seconds per step"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    for name, (module_name, help_text) in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        q = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(q)
        q.set_defaults(_benchmark_run=module.run)


def run(args: argparse.Namespace) -> int:
    return int(args._benchmark_run(args) or 0)
