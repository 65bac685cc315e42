"""One V-HACD decomposition in a child process: ``python -m backend.export.vhacd_child IN.obj OUT.obj RESOLUTION``.

It imports nothing but pybullet: a child that imported trimesh and SciPy spent about 1.5 s of CPU
starting, more than the decomposition of a small object itself (backend.export.collision runs one
child per decomposed object).
"""

import sys


def decompose_file(source: str, target: str, resolution: int) -> None:
    import pybullet

    pybullet.vhacd(source, target, target + ".log", resolution=resolution, concavity=0.001, maxNumVerticesPerCH=64)


if __name__ == "__main__":
    decompose_file(sys.argv[1], sys.argv[2], int(sys.argv[3]))
