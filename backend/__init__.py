"""FIRE3D backend: capture → perception → reconstruction → meshing → export.

Runs out of process (``python -m backend ...`` or ``python -m backend.server``); never
imported by Blender and never imports ``bpy``.
"""

import importlib.machinery
import importlib.util
import os
import sys

# NumPy's BLAS on one thread: the backend parallelises its own work (native OpenMP kernels, thread
# pools), and OpenBLAS's extra threads spin-wait against them on a small machine; a (3.6 M × 3)
# point transform took 0.3–0.8 s of CPU on two BLAS threads against 0.09 s on one, same result.
# Set before NumPy is first imported (any ``backend`` module imports this first); a user's own
# setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


class _Open3DExtrasOnFirstUse:
    """Open3D's own ``__init__`` imports ``open3d.ml`` (Open3D-ML's datasets, which import
    scikit-learn and SciPy's statistics) and ``open3d.visualization`` (Dash and Plotly): about
    2.5 s of CPU at every backend start, for subpackages the backend never uses. This import
    finder makes them load on first use instead (``importlib.util.LazyLoader``); the rest of
    Open3D is untouched."""

    names = frozenset({"open3d.ml", "open3d.visualization"})
    fire3d_open3d_extras = True  # marks the finder across a reload of this module

    def find_spec(self, name, path, target=None):
        if name not in self.names:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = importlib.util.LazyLoader(spec.loader)
        return spec


if not any(getattr(finder, "fire3d_open3d_extras", False) for finder in sys.meta_path):
    sys.meta_path.insert(0, _Open3DExtrasOnFirstUse())
