"""``python -m backend.eval.synth --tier sparse --seed 0 -o DIR``: one benchmark capture with GT."""

import argparse
import os
import sys
import time

from backend.errors import Fire3DError
from backend.eval.synth import RENDERERS, TIER_NAMES, generate_scene


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the Cycles subprocess)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m backend.eval.synth", description=__doc__.splitlines()[0])
    parser.add_argument("--tier", choices=TIER_NAMES, required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("-o", "--output", required=True, help="capture folder to write (replaced when complete)")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--objects", type=int, default=None, help="exact object count (default: 6–16 at random)")
    parser.add_argument("--split", choices=("dev", "test"), default=None,
                        help="design split (default: the seed's: dev 0-999, test 1000-1999)")
    parser.add_argument("--renderer", choices=RENDERERS, default="raycast")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    parser.add_argument("--textured", action="store_true", help="fine random texture on every surface")
    args = parser.parse_args(argv)
    start, cpu_start = time.perf_counter(), _cpu_seconds()
    try:
        out = generate_scene(args.tier, args.seed, args.output, args.width, args.height, args.frames,
                             args.renderer, args.objects, cycles_samples=args.samples,
                             textured=args.textured, split=args.split)
    except Fire3DError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seconds, cpu = time.perf_counter() - start, _cpu_seconds() - cpu_start
    print(f"wrote {out} ({args.frames} frames {args.width}x{args.height}, {args.renderer}) in {seconds:.2f} s wall, "
          f"{cpu:.2f} s CPU ({seconds / args.frames * 1000:.0f} ms/frame wall, "
          f"{cpu / args.frames * 1000:.0f} ms/frame CPU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
