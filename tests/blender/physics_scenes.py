"""Scene folders for test_physics_rest.py, written by the real exporter in the backend environment.

    build/venv-backend/bin/python tests/blender/physics_scenes.py KIND OUT
KIND: ``fragments`` (an armchair's seat and back whose hulls are 4 cm inside each other),
``shallow`` (two crates whose sides overlap by 6 mm), ``floating`` (a box seen 12 cm above a table).
"""

import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository, for backend.export

from backend.export.plain_asset import asset_from_mesh  # noqa: E402
from backend.export.scene_writer import write_scene  # noqa: E402


def standing(extents, x=0.0, y=0.0, z=0.0) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents).apply_translation([x, y, z + extents[2] / 2])


def pose(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def main(kind: str, out: Path) -> None:
    assets = [asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(z=-0.1), "background", kind="background",
                              texture_size=32)]
    if kind == "fragments":
        # what perception hands over when it cuts an armchair at its joints: the seat with its arm,
        # and the back standing on the seat beside the arm; the meshes only touch, but the back
        # stands inside the seat's hull (the wedge its arm spans over the seat)
        seat = trimesh.boolean.union([standing([0.7, 0.6, 0.45]), standing([0.1, 0.6, 0.3], x=0.3, z=0.45)],
                                     engine="manifold")
        assets += [asset_from_mesh(seat, pose(), "obj_000", texture_size=32),
                   asset_from_mesh(standing([0.49, 0.12, 0.35]), pose(-0.0055, 0.24, 0.45), "obj_001", texture_size=32)]
    elif kind == "shallow":
        assets += [asset_from_mesh(standing([0.5, 0.4, 0.4]), pose(), "obj_000", texture_size=32),
                   asset_from_mesh(standing([0.3, 0.3, 0.3]), pose(0.4 - 0.006), "obj_001", texture_size=32)]
    else:
        raise SystemExit(f"unknown scene kind {kind}")
    write_scene(assets, out, engine="geometric", capture_info={"path": f"/captures/{kind}", "frames": 1},
                timings={}, scene_glb=False)


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]))
