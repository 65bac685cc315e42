"""V-HACD decompositions in a child process: ``python -m backend.export.vhacd_child``.

It reads one job per line on standard input, ``IN.obj<TAB>OUT.obj<TAB>RESOLUTION``, and answers
each with a line on standard output, ``done`` or ``failed``, until its input closes. One child
works through several objects: starting one (Python and pybullet) costs about 0.15 s of CPU, as
much as a small object's decomposition. It imports nothing but pybullet: a child that imported
trimesh and SciPy spent about 1.5 s of CPU starting.
"""

import sys


def decompose_file(source: str, target: str, resolution: int) -> None:
    import pybullet

    pybullet.vhacd(source, target, target + ".log", resolution=resolution, concavity=0.001, maxNumVerticesPerCH=64)


def serve() -> None:
    import os

    # pybullet prints its progress on standard output: it goes to the null device, the answers to the
    # original descriptor
    answers = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    import pybullet  # noqa: F401 - loaded now, while the job's perception leaves a core idle (its banner goes to null)
    sys.stdin.reconfigure(encoding="utf-8")  # the parent writes paths in UTF-8 whatever the locale
    for line in sys.stdin:
        source, target, resolution = line.rstrip("\n").split("\t")
        try:
            decompose_file(source, target, int(resolution))
            answers.write("done\n")
        except Exception:  # noqa: BLE001 - the parent falls back to the object's hull
            answers.write("failed\n")


if __name__ == "__main__":
    serve()
