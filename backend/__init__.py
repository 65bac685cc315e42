"""FIRE3D backend: capture → perception → reconstruction → meshing → export.

Runs out of process (``python -m backend ...`` or ``python -m backend.server``); never
imported by Blender and never imports ``bpy``.
"""

import os

# NumPy's BLAS on one thread: the backend parallelises its own work (native OpenMP kernels, thread
# pools), and OpenBLAS's extra threads spin-wait against them on a small machine; a (3.6 M × 3)
# point transform took 0.3–0.8 s of CPU on two BLAS threads against 0.09 s on one, same result.
# Set before NumPy is first imported (any ``backend`` module imports this first); a user's own
# setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
