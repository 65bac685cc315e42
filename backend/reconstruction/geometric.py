"""Geometric engine: amodal voxel fields by visibility carving, weight-free.

For every object at once (all grids packed into one array of sample points):

1. **Carve.** A sample inside the object's support-extended box is *empty* when some camera
   looked through it (it lies in front of the observed depth); *solid* when it holds the
   object's own observed surface; and, when no camera saw it, *solid* if it is closer to this
   object's observed points than to any other instance's (the unseen back and inside of the
   object, but not its neighbour's).
2. **Shape priors.** Overhangs: hidden space under a table top or a seat that, within its
   height slice, opens onto space a camera saw through is empty too (cameras above a table
   rarely see right under its top); samples any depth image passes through wall off real
   insides. Mirror symmetry about the box's vertical mid-planes: when the observed surface
   agrees with its mirror image, hidden samples whose mirror was seen empty are carved too,
   and observed surface is mirrored into hidden space. Supports: a part seen ending just above
   the base reaches down to it (unseen leg tips), and pockets the object closes in on every side,
   its support closing the bottom, are solid (a box's unseen underside).
3. **Field.** Near observed points the signed distance is the point-to-plane distance to the
   nearest observed point (sub-voxel accurate); elsewhere it comes from the smoothed occupancy.
   The field is intersected with the box, so bases are flat on the support and nothing pokes
   out of the box. Attributes (base colour, roughness, metallic) are those of the nearest
   observed point.

The background is the room's closed shell (see :mod:`backend.reconstruction.room`).
"""

import concurrent.futures
from dataclasses import dataclass

import fire3d_native
import numpy as np
from scipy import ndimage

from backend.capture.observations import DepthMargin, count_visibility
from backend.capture.types import Capture
from backend.geometry import transform_points
from backend.job import job_cores
from backend.perception.types import Instances
from backend.reconstruction.config import ReconstructionConfig
from backend.reconstruction.types import ObjectFields


@dataclass
class _Grid:
    """One object's grid in its object frame."""

    dims: np.ndarray
    origin: np.ndarray
    voxel: float
    pose: np.ndarray


def _object_grid(obb, cfg: ReconstructionConfig) -> _Grid:
    ext = np.maximum(obb.extents, 1e-3)
    voxel = max(float(ext.max() / max(cfg.resolution - 2 * cfg.padding_voxels - 1, 4)), cfg.min_voxel_size)
    pad = cfg.padding_voxels * voxel
    lo = np.array([-ext[0] / 2 - pad, -ext[1] / 2 - pad, -pad])
    dims = np.ceil((ext + 2 * pad) / voxel).astype(np.int32) + 1
    # Symmetric about x = 0 and y = 0 so mirroring is an index flip.
    lo[:2] = -(dims[:2] - 1) * voxel / 2
    return _Grid(dims=dims, origin=lo.astype(np.float32), voxel=voxel, pose=obb.pose)


def _axes(g: _Grid) -> list[np.ndarray]:
    """The float32 sample coordinates along each grid axis (object frame)."""
    return [g.origin[a] + np.arange(g.dims[a], dtype=np.float32) * np.float32(g.voxel) for a in range(3)]


def _positions(g: _Grid) -> np.ndarray:
    return np.stack(np.meshgrid(*_axes(g), indexing="ij"), axis=-1).reshape(-1, 3)


def _brick_order(dims: np.ndarray, brick: int = 4) -> np.ndarray:
    """The grid's flat sample indices brick by brick (brick³ neighbours in a row): consecutive
    samples then form compact boxes, which the native visibility count tests whole."""
    full = [-(-int(d) // brick) * brick for d in dims]
    idx = np.full(full, -1, np.int64)
    idx[: dims[0], : dims[1], : dims[2]] = np.arange(int(np.prod(dims))).reshape(tuple(dims))
    idx = idx.reshape(full[0] // brick, brick, full[1] // brick, brick, full[2] // brick, brick)
    idx = idx.transpose(0, 2, 4, 1, 3, 5).reshape(-1)
    return idx[idx >= 0]


def _box_offsets(g: _Grid, extents: np.ndarray) -> list[np.ndarray]:
    """Per axis, each sample's (float64) distance beyond the object-frame box
    [−x/2, x/2] × [−y/2, y/2] × [0, z] along that axis (negative inside)."""
    centre = (0.0, 0.0, extents[2] / 2)
    return [np.abs(axis.astype(np.float64) - centre[a]) - extents[a] / 2 for a, axis in enumerate(_axes(g))]


def _in_box(g: _Grid, extents: np.ndarray) -> np.ndarray:
    """(X·Y·Z,) the samples inside the box (faces included, within a micrometre), from the axes."""
    inside = [q <= 1e-6 for q in _box_offsets(g, extents)]
    return (inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]).reshape(-1)


def _box_sdf(g: _Grid, extents: np.ndarray) -> np.ndarray:
    """(X·Y·Z,) float32 signed distance of each sample to the object-frame box (negative inside),
    separably from the axes (the (N, 3) arithmetic of a point-wise box distance, term by term)."""
    qx, qy, qz = _box_offsets(g, extents)
    ox, oy, oz = (np.maximum(q, 0.0) ** 2 for q in (qx, qy, qz))
    outside = np.sqrt((ox[:, None, None] + oy[None, :, None]) + oz[None, None, :])
    inside = np.minimum(np.maximum(np.maximum(qx[:, None, None], qy[None, :, None]), qz[None, None, :]), 0.0)
    return (outside + inside).astype(np.float32).reshape(-1)


ATTRIBUTE_REACH = 2
"""Samples within this many (Chebyshev) of a zero crossing of the field get attributes: a mesh
vertex's nearest sample lies next to one (surface nets put vertices in cells with a sign change,
and decimation moves them less than a sample further)."""


def _near_zero_crossing(sdf: np.ndarray, reach: int) -> np.ndarray:
    """Samples with both an inside (negative) and an outside sample within ``reach`` samples."""
    inside = sdf < 0
    size = 2 * reach + 1
    return ndimage.maximum_filter(inside, size=size, mode="nearest") & ~ndimage.minimum_filter(
        inside, size=size, mode="nearest")


def _mirror_agreement(occ: np.ndarray, surf: np.ndarray, axis: int) -> float:
    """Share of observed-surface samples whose mirror image across ``axis`` is not carved."""
    n = surf.sum()
    if n == 0:
        return 0.0
    return float((surf & np.flip(occ, axis=axis)).sum() / n)


def _reach_down(occ: np.ndarray, hidden: np.ndarray, free: np.ndarray, base: int, reach: int) -> np.ndarray:
    """Hidden samples that stand an object on its base: in each column whose lowest solid sample
    lies at most ``reach`` samples above the base layer ``base``, with nothing seen free below
    it, the samples below it (a leg's unseen tip, a box's unseen bottom edge). Without them an
    object rests on whichever of its parts happened to be seen down to the floor, and tips."""
    above = occ[:, :, base:]
    lowest = np.where(above.any(axis=2), above.argmax(axis=2), -1)
    free_below = np.cumsum(free[:, :, base:], axis=2)
    seen_free = np.take_along_axis(free_below, np.maximum(lowest - 1, 0)[:, :, None], axis=2)[:, :, 0]
    reaches = (lowest > 0) & (lowest <= reach) & (seen_free == 0)
    k = np.arange(above.shape[2])
    fill = np.zeros_like(occ)
    fill[:, :, base:] = reaches[:, :, None] & (k[None, None, :] < lowest[:, :, None])
    return fill & hidden


def _enclosed(occ: np.ndarray, hidden: np.ndarray, free: np.ndarray, base: int) -> np.ndarray:
    """Hidden pockets the object closes in on every side, with its support closing the bottom: a
    box's or a bag's unseen underside, which lies nearer the floor around it than its own top and
    so went to the floor. A pocket any camera saw into (a shelf's compartment) stays open, and so
    does everything open to the sides (the space under a table)."""
    closed = occ.copy()
    closed[:, :, :base] = True  # the support plane under the base
    labels, _ = ndimage.label(~closed)
    outside = np.union1d(np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                                   labels[:, :, -1].ravel()])), np.unique(labels[free]))
    return ~closed & ~np.isin(labels, outside) & hidden


def reconstruct_objects(capture: Capture, instances: Instances, config: ReconstructionConfig | None = None,
                        job=None) -> ObjectFields:
    """Voxel fields for every object instance of ``instances`` (background excluded), batched."""
    cfg = config or ReconstructionConfig()
    objects = instances.objects
    grids = [_object_grid(inst.obb, cfg) for inst in objects]
    counts = [int(np.prod(g.dims)) for g in grids]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    total = int(offsets[-1])

    owner = np.repeat(np.arange(len(grids)), counts)
    world = np.empty((total, 3), np.float32)
    for b, g in enumerate(grids):
        world[offsets[b]:offsets[b + 1]] = transform_points(g.pose, _positions(g))

    # Inside the support-extended box (not the padding).
    ext = np.stack([inst.obb.extents for inst in objects]) if objects else np.zeros((0, 3))
    in_box = np.concatenate([_in_box(g, ext[b]) for b, g in enumerate(grids)]) if grids else np.zeros(0, bool)

    # 1. Carving evidence from every frame, for every object's samples in one pass.
    if job is not None:
        job.report("reconstruction", 0.05, f"carving {len(objects)} objects")
    bricked = [offsets[b] + _brick_order(g.dims) for b, g in enumerate(grids)]
    candidates = np.concatenate([order[in_box[order]] for order in bricked]) if grids else np.zeros(0, np.int64)
    frames = list(range(0, len(capture.frames), max(cfg.frame_stride, 1)))
    margin = DepthMargin(base=cfg.depth_margin, per_m2=cfg.depth_margin_per_m2)
    vis = count_visibility(capture, world[candidates], margin, frames=frames)
    seen = vis.observed
    free = (vis.free > 0) & (vis.free > cfg.free_fraction * np.maximum(seen, 1))
    not_free = np.zeros(total, bool)
    not_free[candidates[~free]] = True

    # Which instance owns each remaining sample: the nearest observed point's.
    labels = np.full(len(instances.points), -1, np.int64)  # -1 = background / unlabelled
    for b, inst in enumerate(objects):
        labels[inst.point_indices] = b
    # The nearest observed point of each sample (one native exact query: cKDTree's distances, ties to
    # the lowest index), each searched only as far as it is used. A sample still solid after
    # carving keeps its nearest point however far: whose point it is decides whether it stays solid
    # (deep insides). Every other sample only within its grid's surface band, for the field's
    # plane distance. Colours are looked up afterwards, only where meshing reads them.
    # Asked brick by brick: a brick's unbounded queries share one candidate search.
    voxels = np.array([g.voxel for g in grids], np.float64)
    band = np.minimum(cfg.surface_band_voxels * voxels, cfg.attribute_radius)
    bricks = np.concatenate(bricked) if grids else np.zeros(0, np.int64)
    dist_all, nn_all = np.empty(total), np.empty(total, np.int64)
    dist_all[bricks], nn_all[bricks] = fire3d_native.nearest_points(
        instances.points, world[bricks], np.where(not_free, np.inf, band[owner])[bricks])
    labels = np.append(labels, -1)  # index len(points) = no point within the bound

    # Own observed surface is always solid (thin parts: legs, shelf boards).
    own_pts = [instances.points[inst.point_indices] for inst in objects]
    surf = np.zeros(total, bool)
    for b, g in enumerate(grids):
        if len(own_pts[b]) == 0:
            continue
        p_local = transform_points(np.linalg.inv(g.pose), own_pts[b])
        idx = np.round((p_local - g.origin) / g.voxel).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < g.dims), axis=1)
        idx = idx[ok]
        flat = (idx[:, 0] * g.dims[1] + idx[:, 1]) * g.dims[2] + idx[:, 2]
        surf[offsets[b] + flat] = True
    surf &= in_box
    solid = not_free & (labels[nn_all] == owner)
    solid |= surf

    if job is not None:
        job.report("reconstruction", 0.5, "shape prior and fields")
    # 2. Shape priors, per object on its small grid.
    seen_free = np.zeros(total, bool)
    seen_free[candidates[free]] = True
    seen_surface = np.zeros(total, bool)
    seen_surface[candidates[vis.surface > 0]] = True
    slice_4_z = np.zeros((3, 3, 3), bool)  # 4-connected within one height slice (axes X, Y, Z)
    slice_4_z[1, 1, 1] = slice_4_z[0, 1, 1] = slice_4_z[2, 1, 1] = slice_4_z[1, 0, 1] = slice_4_z[1, 2, 1] = True
    def shape_priors(b: int) -> None:
        g = grids[b]
        s = slice(offsets[b], offsets[b + 1])
        shape = tuple(g.dims)
        occ, sf, fr, box, ss = (a[s].reshape(shape) for a in (solid, surf, seen_free, in_box, seen_surface))
        hidden = box & ~fr & ~sf
        # Overhangs: hidden space under a table top or seat that, within its height slice, opens
        # onto space a camera saw through is empty too. Samples any depth image passes through
        # (a dense shell as thick as the depth margin) wall off real insides.
        barrier = ss | sf
        labels_open, _ = ndimage.label((hidden | fr) & ~barrier, structure=slice_4_z)
        touching_free = np.unique(labels_open[fr & ~barrier])
        touching_free = touching_free[touching_free > 0]
        occ &= ~(hidden & ~barrier & np.isin(labels_open, touching_free))
        # Mirror symmetry about the box's vertical mid-planes (index flips: grids are symmetric).
        for axis in (0, 1):
            if _mirror_agreement(occ, sf, axis) >= cfg.symmetry_agreement:
                occ &= ~(hidden & np.flip(fr, axis=axis))
                occ |= hidden & np.flip(sf, axis=axis) & box
        occ |= _reach_down(occ & box, hidden, fr, cfg.padding_voxels, int(cfg.base_reach / g.voxel))
        occ |= _enclosed(occ & box, hidden, fr, cfg.padding_voxels)
        solid[s] = occ.reshape(-1)

    # 3. Signed distance: point-to-plane near observations, smoothed occupancy elsewhere.
    sdf = np.empty(total, np.float32)
    normals = np.asarray(instances.normals, np.float32)
    near_surface = np.zeros(total, bool)
    def signed_distance(b: int) -> None:
        g = grids[b]
        s = slice(offsets[b], offsets[b + 1])
        shape = tuple(g.dims)
        occ = solid[s].reshape(shape)
        # Occupancy beyond the box repeats the nearest in-box sample, so smoothing does not pull
        # the surface inwards at the box faces; the box itself cuts the shape afterwards.
        half_ext = np.array([ext[b, 0] / 2, ext[b, 1] / 2, ext[b, 2]])
        axes = [g.origin[a] + np.arange(g.dims[a]) * g.voxel for a in range(3)]
        lo_hi = [(np.searchsorted(axes[a], (-half_ext[a] if a < 2 else 0.0) - 1e-6),
                  np.searchsorted(axes[a], half_ext[a] + 1e-6) - 1) for a in range(3)]
        clamp = [np.clip(np.arange(g.dims[a]), lo, max(lo, hi)) for a, (lo, hi) in enumerate(lo_hi)]
        extended = occ[np.ix_(*clamp)]
        blurred = ndimage.gaussian_filter(extended.astype(np.float32), sigma=0.6, mode="nearest")
        field = ((0.5 - blurred) * (2.0 * g.voxel)).reshape(-1)
        near = (dist_all[s] < cfg.surface_band_voxels * g.voxel) & (labels[nn_all[s]] == b)
        if near.any():
            p = instances.points[nn_all[s][near]]
            n = normals[nn_all[s][near]]
            plane = np.einsum("ij,ij->i", world[s][near] - p, n).astype(np.float32)
            # Keep the carved topology: the plane distance only refines where signs agree.
            agree = np.sign(plane) == np.sign(field[near])
            idx = np.flatnonzero(near)[agree]
            field[idx] = plane[agree]
        # Intersect with the box: the zero crossing lands exactly on its faces (flat base on the support).
        sdf[s] = np.maximum(field, _box_sdf(g, ext[b]))
        near_surface[s] = _near_zero_crossing(sdf[s].reshape(shape), ATTRIBUTE_REACH).reshape(-1)

    # Objects are independent in steps 2 and 3, and NumPy and SciPy's filters release the GIL: each
    # step works on the objects one thread per core.
    with concurrent.futures.ThreadPoolExecutor(max_workers=job_cores()) as pool:
        list(pool.map(shape_priors, range(len(grids))))
        list(pool.map(signed_distance, range(len(grids))))

    # 4. Attributes (base colour, roughness, metallic) of the nearest observed point, within the
    # attribute radius (a solid sample's however far), at the samples near the surface: meshing
    # reads a mesh vertex's nearest sample and nothing else.
    attributes = np.empty((total, 5), np.float32)
    attributes[:, :3] = 0.5
    attributes[:, 3] = cfg.default_roughness
    attributes[:, 4] = cfg.default_metallic
    lookup = np.flatnonzero(near_surface & (nn_all == len(instances.points)) & ~not_free)
    if len(lookup):
        _, nn_all[lookup] = fire3d_native.nearest_points(instances.points, world[lookup], cfg.attribute_radius)
    coloured = np.flatnonzero(near_surface & (nn_all < len(instances.points)))
    attributes[coloured, :3] = np.asarray(instances.colors, np.float32)[nn_all[coloured]]
    return ObjectFields(
        ids=[inst.id for inst in objects],
        kinds=["object"] * len(objects),
        names=[inst.id.replace("obj_", "object_") for inst in objects],
        poses=np.stack([g.pose for g in grids]) if grids else np.zeros((0, 4, 4)),
        obbs=[inst.obb for inst in objects],
        confidences=np.array([inst.score for inst in objects], np.float32),
        dims=np.stack([g.dims for g in grids]).astype(np.int32) if grids else np.zeros((0, 3), np.int32),
        origin=np.stack([g.origin for g in grids]).astype(np.float32) if grids else np.zeros((0, 3), np.float32),
        voxel_size=np.array([g.voxel for g in grids], np.float32),
        offsets=offsets,
        sdf=sdf,
        attributes=attributes,
    )


class GeometricReconstruction:
    """Visibility carving (this module) behind the reconstruction engine protocol."""

    def __init__(self, config):
        self.config = config.reconstruction

    def reconstruct(self, capture: Capture, instances: Instances, job) -> ObjectFields:
        return reconstruct_objects(capture, instances, self.config, job=job)
