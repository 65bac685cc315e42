"""Collision shapes that do not fight: convex pieces for objects whose convex hull overlaps a neighbour.

A rigid-body solver (Blender's Bullet, UsdPhysics, pybullet) collides a dynamic object through
its convex hull. For a desk with a chair tucked under it, a shelf holding items or a table over a
stool, that hull fills the space the neighbour stands in, and the solver throws the two apart at
the first frame. Those objects, and only those (a decomposition costs about a second each), get a
convex decomposition instead: V-HACD (through pybullet), each piece written as its own GLB.

V-HACD runs in child processes (``python -m backend.export.collision IN.obj OUT.obj RES``), one
per core: it holds the interpreter while it works and prints its progress, and a child can be
killed at once when the job is cancelled.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from backend.geometry import transform_points
from backend.meshing.types import ObjectAsset

CONCAVE_RATIO = 1.3
"""An object whose convex hull holds this many times its own volume is concave enough for its
hull to reach into a neighbour's space (a desk, a shelf); a box or a vase is not decomposed."""


def overlapping_concave(assets: list[ObjectAsset], offsets: dict[str, np.ndarray], welded: dict[str, trimesh.Trimesh],
                        tolerance_m: float = 0.005) -> list[str]:
    """Ids of the concave objects whose convex hull, at its settled pose, reaches more than
    ``tolerance_m`` into another object's hull; ``welded``: each object's welded mesh, by id."""
    objects = [a for a in assets if a.kind == "object"]
    world = [transform_points(a.pose, np.asarray(a.vertices, np.float64)) + offsets[a.id] for a in objects]
    bounds = np.array([[w.min(axis=0), w.max(axis=0)] for w in world]).reshape(-1, 2, 3)
    pairs = [(i, j) for i in range(len(objects)) for j in range(i + 1, len(objects))
             if np.all(bounds[i, 0] < bounds[j, 1]) and np.all(bounds[j, 0] < bounds[i, 1])]
    concave = {}
    for k in sorted({k for pair in pairs for k in pair}):
        mesh = welded[objects[k].id]
        volume = mesh.volume if mesh.is_watertight else 0.0
        concave[k] = volume <= 0 or mesh.convex_hull.volume > CONCAVE_RATIO * volume
    pairs = [(i, j) for i, j in pairs if concave[i] or concave[j]]
    if not pairs:
        return []
    pybullet = _pybullet()
    client = pybullet.connect(pybullet.DIRECT)
    try:
        bodies = {k: pybullet.createMultiBody(0, pybullet.createCollisionShape(
                      pybullet.GEOM_MESH, vertices=world[k].tolist(), physicsClientId=client), physicsClientId=client)
                  for k in sorted({k for pair in pairs for k in pair})}
        chosen = set()
        for i, j in pairs:
            if all(k in chosen or not concave[k] for k in (i, j)):
                continue
            contacts = pybullet.getClosestPoints(bodies[i], bodies[j], 0.0, physicsClientId=client)
            if contacts and -min(c[8] for c in contacts) > tolerance_m:
                chosen.update(k for k in (i, j) if concave[k])
        return [objects[k].id for k in sorted(chosen)]
    finally:
        pybullet.disconnect(physicsClientId=client)


def _pybullet():
    """pybullet, imported without its build-time banner on standard output (the CLI's own output)."""
    if "pybullet" not in sys.modules:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            os.dup2(2, 1)
            import pybullet  # noqa: F401
        finally:
            os.dup2(saved, 1)
            os.close(saved)
    return sys.modules["pybullet"]


def tips_over(mesh: trimesh.Trimesh, extents: np.ndarray, contact_m: float = 0.01, margin: float = 0.1) -> bool:
    """Would the object (its welded mesh), standing on its base as reconstructed, fall over? True when its centre of
    mass, or its object origin (the bottom centre of its box, which Blender takes as the centre of
    mass), lies outside the polygon of the vertices that touch the base, or closer than ``margin`` ×
    its smaller footprint side to that polygon's edge: a table whose far legs no camera saw stands on
    two legs and a top."""
    from scipy.spatial import ConvexHull, QhullError

    vertices = np.asarray(mesh.vertices)
    contact = vertices[vertices[:, 2] < vertices[:, 2].min() + contact_m, :2]
    try:
        polygon = ConvexHull(contact)
    except (QhullError, ValueError):  # fewer than three points, or all on a line: a knife edge
        return True
    centre = (mesh.center_mass if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull.center_mass)[:2]
    inset = margin * float(min(extents[0], extents[1]))
    distances = np.array([[0.0, 0.0], centre]) @ polygon.equations[:, :2].T + polygon.equations[:, 2]
    return bool(np.any(distances.max(axis=1) > -inset))


def standing_hull(vertices: np.ndarray, extents: np.ndarray) -> trimesh.Trimesh:
    """The convex hull of the object and the bottom face of its box: what it collides through when it
    would otherwise tip over (its unseen legs, or the unseen part of its base, stand in)."""
    vertices = np.asarray(vertices, np.float64)
    x, y, z = extents[0] / 2, extents[1] / 2, vertices[:, 2].min()
    corners = np.array([[-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z]])
    return trimesh.convex.convex_hull(np.vstack([vertices, corners]))


def _read_pieces(path: Path) -> list[np.ndarray]:
    pieces, current = [], None
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            current = []
            pieces.append(current)
        elif line.startswith("v ") and current is not None:
            current.append([float(x) for x in line.split()[1:4]])
    return [np.asarray(p, np.float64) for p in pieces if len(p) >= 4]


def convex_pieces(meshes: list[trimesh.Trimesh], resolution: int = 50000, job=None) -> list[list[trimesh.Trimesh]]:
    """A convex decomposition of each (welded) mesh: its pieces as closed convex meshes, in the
    mesh's own frame. A mesh V-HACD cannot split keeps its convex hull as its one piece."""
    results: list[list[trimesh.Trimesh] | None] = [None] * len(meshes)
    with tempfile.TemporaryDirectory(prefix="fire3d-vhacd-") as tmp:
        waiting = list(range(len(meshes)))
        running: dict[int, subprocess.Popen] = {}
        try:
            while waiting or running:
                while waiting and len(running) < max(os.cpu_count() or 1, 1):
                    k = waiting.pop(0)
                    meshes[k].export(Path(tmp, f"{k}.obj"))
                    running[k] = subprocess.Popen(
                        [sys.executable, "-m", "backend.export.collision", str(Path(tmp, f"{k}.obj")),
                         str(Path(tmp, f"{k}_pieces.obj")), str(resolution)],
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=Path(__file__).resolve().parents[2])
                for k, process in list(running.items()):
                    if process.poll() is None:
                        continue
                    del running[k]
                    out = Path(tmp, f"{k}_pieces.obj")
                    pieces = _read_pieces(out) if process.returncode == 0 and out.is_file() else []
                    # V-HACD's pieces overshoot by up to a voxel: keep them inside the object's bounds,
                    # or a desk would stand on pieces poking through the floor
                    low, high = meshes[k].bounds
                    results[k] = ([trimesh.convex.convex_hull(np.clip(p, low, high)) for p in pieces]
                                  or [meshes[k].convex_hull])
                if job is not None:
                    job.check()
                time.sleep(0.01)
        finally:
            for process in running.values():  # cancelled: leave no child behind
                process.kill()
                process.wait()
    return results


def _decompose_file(source: str, target: str, resolution: int) -> None:
    _pybullet().vhacd(source, target, target + ".log", resolution=resolution, concavity=0.001, maxNumVerticesPerCH=64)


if __name__ == "__main__":
    _decompose_file(sys.argv[1], sys.argv[2], int(sys.argv[3]))
