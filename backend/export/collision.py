"""Collision shapes that do not fight: convex pieces for objects whose convex hull holds a neighbour.

A rigid-body solver (Blender's Bullet, UsdPhysics, pybullet) collides a dynamic object through
its convex hull. For a desk with a chair tucked under it, a shelf holding items or a table over a
stool, that hull fills the space the neighbour stands in, and the solver throws the two apart at
the first frame. Those objects, and only those (:func:`overlapping_concave`: the hull holds the
neighbour's surface deeper than the rest pass pushes apart), get a convex decomposition instead,
each piece written as its own GLB.

``convex_pieces`` (the default) runs V-HACD through pybullet in child processes
(``backend.export.vhacd_child``, :class:`VhacdWorkers`), one per core the job may use, each taking the next object
when it is done: V-HACD holds the interpreter while it works, and a child can be killed at once when
the job is cancelled.
``voxel_pieces`` is our own decomposition (``physics.decomposition: voxel``): the solid is
voxelised, cut along its box axes where its cross-section changes most, and each piece is the hull
of the object's own surface points in it, so no piece reaches beyond the surface. It takes about half
V-HACD's CPU, but its pieces' roofs slope where the surface under them rises, and an item on such a
roof tilts (a test-split room kept 8 of 9 rigid bodies still against V-HACD's 9), so V-HACD stays the
default.
"""

import contextlib
import os
import queue
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import trimesh

from backend.export.settle import MAX_SHAPE_PUSH_M, SHAPE_MARGIN_M
from backend.geometry import transform_points
from backend.job import job_cores
from backend.meshing.types import ObjectAsset

CONCAVE_RATIO = 1.3
"""An object whose convex hull holds this many times its own volume is concave enough for its
hull to reach into a neighbour's space (a desk, a shelf); a box or a vase is not decomposed."""


SURFACE_POINTS = 1000
"""Surface samples per neighbour (besides its vertices) that a hull is tested against: a decimated desk
top is two triangles, and its corners alone would never lie inside a chair's hull."""


def overlapping_concave(assets: list[ObjectAsset], offsets: dict[str, np.ndarray], welded: dict[str, trimesh.Trimesh],
                        tolerance_m: float = MAX_SHAPE_PUSH_M - 2 * SHAPE_MARGIN_M) -> list[str]:
    """Ids of the concave objects whose convex hull, at its settled pose, holds a neighbour's surface
    deeper than ``tolerance_m``: a desk's hull swallowing the chair under it. A hull that only grazes a
    neighbour (a chair's hull reaching 7 mm into the desk top over it) keeps its hull: the collision
    shapes' rest pass pushes that apart (by default up to the deepest overlap it pushes, less the
    shapes' margins), and pieces would not spare the push. ``welded``: each object's welded mesh, by id."""
    objects = [a for a in assets if a.kind == "object"]
    # neighbours: objects whose hulls' boxes overlap (a hull's vertices bound it as the whole mesh does)
    world = [transform_points(a.pose, np.asarray(welded[a.id].convex_hull.vertices, np.float64)) + offsets[a.id]
             for a in objects]
    bounds = np.array([[w.min(axis=0), w.max(axis=0)] for w in world]).reshape(-1, 2, 3)
    neighbours: dict[int, list[int]] = {}
    for i in range(len(objects)):
        for j in range(i + 1, len(objects)):
            if np.all(bounds[i, 0] < bounds[j, 1]) and np.all(bounds[j, 0] < bounds[i, 1]):
                neighbours.setdefault(i, []).append(j)
                neighbours.setdefault(j, []).append(i)
    surface: dict[int, np.ndarray] = {}  # world points of a neighbour's surface, sampled once

    def surface_of(j: int) -> np.ndarray:
        if j not in surface:
            mesh = welded[objects[j].id]
            points = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, SURFACE_POINTS, seed=0)[0]])
            surface[j] = transform_points(objects[j].pose, points) + offsets[objects[j].id]
        return surface[j]

    chosen = []
    for k in sorted(neighbours):
        mesh = welded[objects[k].id]
        volume = mesh.volume if mesh.is_watertight else 0.0
        hull = mesh.convex_hull
        if volume > 0 and hull.volume <= CONCAVE_RATIO * volume:
            continue
        # depth inside the hull = the least distance below its face planes, in the object's own frame
        normals = np.asarray(hull.face_normals)
        levels = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles)[:, 0])
        to_local = np.linalg.inv(np.asarray(objects[k].pose, np.float64))
        for j in neighbours[k]:
            points = surface_of(j)
            points = points[np.all((points > bounds[k, 0]) & (points < bounds[k, 1]), axis=1)]
            points = transform_points(to_local, points - offsets[objects[k].id])
            if len(points) and float(np.min(levels - points @ normals.T, axis=1).max()) > tolerance_m:
                chosen.append(objects[k].id)
                break
    return chosen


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


def tips_over(mesh: trimesh.Trimesh, extents: np.ndarray, contact_m: float = 0.01, margin: float = 0.1,
              mass_kg: float = 1.0, load: list[tuple[np.ndarray, float]] = ()) -> bool:
    """Would the object (its welded mesh), standing on its base as reconstructed, fall over? True when its centre of
    mass, or its object origin (the bottom centre of its box, which Blender takes as the centre of
    mass), lies outside the polygon of the vertices that touch the base, or closer than ``margin`` ×
    its smaller footprint side to that polygon's edge: a table whose far legs no camera saw stands on
    two legs and a top. ``load``: (xy in the object's frame, kg) of what rests on it, which moves the
    centre of mass: a table on three legs tips under a heavy box on its fourth corner."""
    from scipy.spatial import ConvexHull, QhullError

    vertices = np.asarray(mesh.vertices)
    contact = vertices[vertices[:, 2] < vertices[:, 2].min() + contact_m, :2]
    try:
        polygon = ConvexHull(contact)
    except (QhullError, ValueError):  # fewer than three points, or all on a line: a knife edge
        return True
    centre = (mesh.center_mass if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull.center_mass)[:2]
    inset = margin * float(min(extents[0], extents[1]))
    own = np.array([[0.0, 0.0], centre])
    if load:
        extra = sum(kg for _, kg in load)
        weighted = sum(np.asarray(xy, np.float64) * kg for xy, kg in load)
        own = (own * mass_kg + weighted) / (mass_kg + extra)
    distances = own @ polygon.equations[:, :2].T + polygon.equations[:, 2]
    return bool(np.any(distances.max(axis=1) > -inset))


def standing_hull(vertices: np.ndarray, extents: np.ndarray) -> trimesh.Trimesh:
    """The convex hull of the object and the bottom face of its box: what it collides through when it
    would otherwise tip over (its unseen legs, or the unseen part of its base, stand in)."""
    vertices = np.asarray(vertices, np.float64)
    x, y, z = extents[0] / 2, extents[1] / 2, vertices[:, 2].min()
    corners = np.array([[-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z]])
    return trimesh.convex.convex_hull(np.vstack([vertices, corners]))


def corner_pads(vertices: np.ndarray, extents: np.ndarray, thickness_m: float = 0.01) -> list[trimesh.Trimesh]:
    """Four small pads under the corners of the object's box: the extra convex pieces that stand a
    decomposed object on its footprint when it would tip over, where its unseen legs would be
    (``standing_hull`` would fill the space its pieces keep free under it, and so would a plate)."""
    x, y, z = extents[0] / 2, extents[1] / 2, float(np.asarray(vertices)[:, 2].min())
    side = min(0.05, 0.15 * float(min(extents[0], extents[1])))
    return [trimesh.creation.box(bounds=[[sx * x - (sx > 0) * side, sy * y - (sy > 0) * side, z],
                                         [sx * x + (sx < 0) * side, sy * y + (sy < 0) * side, z + thickness_m]])
            for sx in (-1, 1) for sy in (-1, 1)]


SCORING_POINTS = 800
"""Surface points, at most, a candidate cut's hulls are measured on."""


def voxel_pieces(meshes: list[trimesh.Trimesh], resolution: int = 50000, concave_ratio: float = 1.25,
                 max_pieces: int = 16, job=None) -> list[list[trimesh.Trimesh]]:
    """A convex decomposition of each (welded, closed) mesh, in its own frame: recursive cuts of its
    voxelised solid (``resolution`` voxels in its bounding box) until each piece's hull holds at
    most ``concave_ratio`` times the piece's volume, or ``max_pieces`` are made."""
    out = []
    for mesh in meshes:
        out.append(_voxel_pieces(mesh, resolution, concave_ratio, max_pieces) or [mesh.convex_hull])
        if job is not None:
            job.check()
    return out


def _solid_voxels(mesh: trimesh.Trimesh, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupancy of the mesh's bounding box on a grid of about ``resolution`` cells (bool (X, Y, Z)),
    the grid's low corner and its cell size per axis."""
    import open3d as o3d

    low, high = mesh.bounds
    extent = np.maximum(high - low, 1e-6)
    cell = float(np.cbrt(np.prod(extent) / resolution))
    dims = np.maximum(np.round(extent / cell).astype(np.int64), 1)
    step = extent / dims
    axes = [low[a] + (np.arange(dims[a]) + 0.5) * step[a] for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    occupied = scene.compute_occupancy(o3d.core.Tensor(centres)).numpy().reshape(tuple(dims)).astype(bool)
    return occupied, low, step


def _hull_volume(points: np.ndarray, at_most: int | None = None) -> float:
    """Volume of the points' convex hull (of every k-th point, when there are more than ``at_most``:
    enough to compare cuts, at a fraction of the cost)."""
    from scipy.spatial import ConvexHull, QhullError

    if at_most is not None and len(points) > at_most:
        points = points[::-(-len(points) // at_most)]
    try:
        return float(ConvexHull(points).volume) if len(points) >= 4 else 0.0
    except (QhullError, ValueError):  # flat or degenerate
        return 0.0


def _voxel_pieces(mesh: trimesh.Trimesh, resolution: int, concave_ratio: float, max_pieces: int
                  ) -> list[trimesh.Trimesh]:
    from scipy import ndimage

    occupied, low, step = _solid_voxels(mesh, resolution)
    if not occupied.any():
        return []
    cell_volume = float(np.prod(step))
    shape = np.array(occupied.shape)
    # The surface as points no further apart than about a voxel (a decimated flat face can span the
    # whole object, so its corners alone would not do): the mesh's vertices and even samples.
    samples = int(min(20 * resolution, max(1000, 2 * mesh.area / float(np.mean(step)) ** 2)))
    surface = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, samples, seed=0)[0]])
    # Each point belongs to its nearest solid voxel (the surface lies within a voxel of them).
    cell = np.clip(np.floor((surface - low) / step).astype(np.int64), 0, shape - 1)
    _, nearest = ndimage.distance_transform_edt(~occupied, return_indices=True)
    point_voxel = np.ravel_multi_index(tuple(nearest[:, cell[:, 0], cell[:, 1], cell[:, 2]]), tuple(shape))
    region = np.full(occupied.size, -1, np.int64)  # region id of each voxel
    connect = np.ones((3, 3, 3), bool)

    def components(voxels: np.ndarray) -> list[np.ndarray]:  # (N, 3) voxel indices → connected parts
        mask = np.zeros(occupied.shape, bool)
        mask[tuple(voxels.T)] = True
        labels, count = ndimage.label(mask, structure=connect)
        flat = labels[tuple(voxels.T)]
        return [voxels[flat == k] for k in range(1, count + 1)]

    def points_of(voxels: np.ndarray, tag: int, every: int = 1) -> np.ndarray:
        region[np.ravel_multi_index(tuple(voxels.T), tuple(shape))] = tag
        return surface[::every][region[point_voxel[::every]] == tag]

    every = -(-len(surface) // (4 * SCORING_POINTS))  # cuts are compared on a subset of the points

    def score(voxels: np.ndarray) -> float:
        nonlocal tag
        tag += 1
        return _hull_volume(points_of(voxels, tag, every), SCORING_POINTS)

    queue = components(np.argwhere(occupied))
    done: list[np.ndarray] = []
    tag = 0
    while queue:
        queue.sort(key=len)
        voxels = queue.pop()  # the largest first, so the cap on pieces falls on small ones
        hull = score(voxels)
        if hull <= concave_ratio * len(voxels) * cell_volume or len(done) + len(queue) + 2 > max_pieces:
            done.append(voxels)
            continue
        best = None
        for axis in range(3):
            coords = voxels[:, axis]
            first, last = int(coords.min()), int(coords.max())
            if last - first < 2:
                continue
            # Cut where the cross-section changes most (a table top over its legs, a shelf board
            # between its sides), or through the middle.
            jumps = np.abs(np.diff(np.log1p(np.bincount(coords - first))))
            for cut in sorted({*(np.argsort(-jumps, kind="stable")[:2] + first + 1).tolist(), (first + last + 1) // 2}):
                below = coords < cut
                volume = score(voxels[below]) + score(voxels[~below])
                if best is None or volume < best[0]:
                    best = (volume, below)
        if best is None or best[0] >= 0.95 * hull:
            done.append(voxels)  # no cut helps
            continue
        queue += components(voxels[best[1]]) + components(voxels[~best[1]])
    pieces = [_hull_mesh(points_of(voxels, -2 - k)) for k, voxels in enumerate(done)]
    return [p for p in pieces if p is not None]


def _hull_mesh(points: np.ndarray) -> trimesh.Trimesh | None:
    """The points' convex hull as a closed mesh with outward faces, or None when it is flat. Built
    from Qhull's facets directly: ``trimesh.convex.convex_hull`` spends ten times as long repairing
    a hull that needs no repair."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    if hull.volume <= 0:
        return None
    used, faces = np.unique(hull.simplices, return_inverse=True)
    faces = faces.reshape(-1, 3)
    corners = hull.points[used]
    normals = np.cross(corners[faces[:, 1]] - corners[faces[:, 0]], corners[faces[:, 2]] - corners[faces[:, 0]])
    inward = np.einsum("ij,ij->i", normals, hull.equations[:, :3]) < 0  # Qhull's facet normals point out
    faces[inward] = faces[inward][:, ::-1]
    return trimesh.Trimesh(corners, faces, process=False)


def _read_pieces(path: Path) -> list[np.ndarray]:
    pieces, current = [], None
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            current = []
            pieces.append(current)
        elif line.startswith("v ") and current is not None:
            current.append([float(x) for x in line.split()[1:4]])
    return [np.asarray(p, np.float64) for p in pieces if len(p) >= 4]


def _write_obj(path: Path, mesh: trimesh.Trimesh) -> None:
    """The mesh as a Wavefront OBJ for V-HACD: vertices and triangles only, written in one formatting
    pass (trimesh's exporter takes three to five times as long on a 5000-face mesh)."""
    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64) + 1
    path.write_text(("v %.8f %.8f %.8f\n" * len(vertices)) % tuple(vertices.ravel())
                    + ("f %d %d %d\n" * len(faces)) % tuple(faces.ravel()), encoding="ascii", newline="\n")


def convex_pieces(meshes: list[trimesh.Trimesh], resolution: int = 50000, job=None,
                  workers: "VhacdWorkers | None" = None) -> list[list[trimesh.Trimesh]]:
    """A convex decomposition of each (welded) mesh: its pieces as closed convex meshes, in the
    mesh's own frame. A mesh V-HACD cannot split keeps its convex hull as its one piece. ``workers``:
    children started ahead of time (:class:`VhacdWorkers`); without them the call starts its own."""
    if not meshes:
        return []
    if workers is not None:
        return workers.decompose(meshes, resolution, job)
    with VhacdWorkers(min(job_cores(), len(meshes))) as own:
        return own.decompose(meshes, resolution, job)


class VhacdWorkers:
    """Child processes that run V-HACD (``backend.export.vhacd_child``), each taking the next object
    when it is done. Starting one costs about 0.15 s of CPU (Python and pybullet), so a job starts
    them when it starts, while perception leaves a core idle, instead of after meshing, when baking
    keeps both cores busy. Leaving the ``with`` block kills and reaps every child: a job done,
    failed or cancelled leaves none behind."""

    def __init__(self, count: int | None = None):
        """``count`` children; by default one per core the job may use (a batch worker's share)."""
        self.count = max(1, count or job_cores())
        self._workers: list[subprocess.Popen] = []
        self._answers: queue.Queue = queue.Queue()  # (worker, its answer line; "" once it has exited)
        self._tmp = tempfile.TemporaryDirectory(prefix="fire3d-vhacd-")
        self._calls = 0

    def __enter__(self) -> "VhacdWorkers":
        try:
            self._top_up()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _top_up(self) -> None:
        """Start children until ``count`` are alive."""
        self._workers = [w for w in self._workers if w.poll() is None]
        while len(self._workers) < self.count:
            worker = subprocess.Popen([sys.executable, "-m", "backend.export.vhacd_child"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                      encoding="utf-8", cwd=Path(__file__).resolve().parents[2])
            self._workers.append(worker)
            threading.Thread(target=self._listen, args=(worker,), daemon=True).start()

    def _listen(self, worker: subprocess.Popen) -> None:  # a thread per child: pipes cannot be polled on every OS
        for line in worker.stdout:
            self._answers.put((worker, line))
        self._answers.put((worker, ""))

    def decompose(self, meshes: list[trimesh.Trimesh], resolution: int, job=None) -> list[list[trimesh.Trimesh]]:
        """:func:`convex_pieces` of ``meshes`` on these children (a child that died is replaced first)."""
        try:
            return self._decompose(meshes, resolution, job)
        except BaseException:  # cancelled: children may be mid-object, with answers still to come
            self.close()
            raise

    def _decompose(self, meshes: list[trimesh.Trimesh], resolution: int, job) -> list[list[trimesh.Trimesh]]:
        pieces: list[list[trimesh.Trimesh] | None] = [None] * len(meshes)
        if meshes:
            self._top_up()
        self._calls += 1
        tmp = Path(self._tmp.name)
        waiting = list(range(len(meshes)))
        busy: dict[subprocess.Popen, int] = {}
        retried: set[int] = set()  # an object whose child died gets one other child, then its hull

        def give(worker: subprocess.Popen) -> None:
            k = waiting.pop(0)
            source, target = tmp / f"{self._calls}_{k}.obj", tmp / f"{self._calls}_{k}_pieces.obj"
            _write_obj(source, meshes[k])
            try:
                worker.stdin.write(f"{source}\t{target}\t{resolution}\n")
                worker.stdin.flush()
            except OSError:  # it died since its last answer: another child takes the object
                waiting.insert(0, k)
                return
            busy[worker] = k

        for worker in self._workers[:len(meshes)]:
            give(worker)
        while busy:
            try:
                worker, answer = self._answers.get(timeout=0.05)
            except queue.Empty:
                worker, answer = None, None
            if worker in busy:  # an idle child that exits has nothing to report
                k = busy.pop(worker)
                out = tmp / f"{self._calls}_{k}_pieces.obj"
                if answer == "done\n" and out.is_file():
                    # V-HACD's pieces overshoot by up to a voxel: keep them inside the object's bounds,
                    # or a desk would stand on pieces poking through the floor
                    low, high = meshes[k].bounds
                    pieces[k] = [trimesh.convex.convex_hull(np.clip(p, low, high)) for p in _read_pieces(out)]
                elif not answer and k not in retried:  # it died, perhaps before taking the object: once more
                    retried.add(k)
                    waiting.insert(0, k)
                if answer and waiting:
                    give(worker)
                idle = [w for w in self._workers if w not in busy and w is not worker and w.poll() is None]
                while waiting and idle:  # an object put back, and a child with nothing to do
                    give(idle.pop())
            if waiting and not busy:  # every child died
                break
            if job is not None:
                job.check()
        return [found or [mesh.convex_hull] for found, mesh in zip(pieces, meshes, strict=True)]

    def close(self) -> None:
        """Kill and reap every child and remove the working folder (safe to call twice)."""
        for worker in self._workers:
            worker.kill()
        for worker in self._workers:
            worker.wait()
            with contextlib.suppress(OSError):  # a pipe to a child that died holding unsent bytes
                worker.stdin.close()
        self._workers = []
        self._tmp.cleanup()
