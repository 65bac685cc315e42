"""A backend process starts without loading what it never uses."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_open3d_extras_load_only_on_first_use():
    # open3d's own __init__ imports open3d.ml (scikit-learn) and open3d.visualization (Dash):
    # 2.5 s of CPU at every start of `python -m backend ...` for nothing the backend calls
    code = ("import sys, backend.export.settle, open3d as o3d\n"
            "assert 'sklearn' not in sys.modules and 'dash' not in sys.modules, 'extras loaded at import'\n"
            "o3d.t.geometry.RaycastingScene()\n"
            "assert callable(o3d.visualization.draw_geometries) and o3d.ml.datasets is not None\n"
            "assert 'sklearn' in sys.modules\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
