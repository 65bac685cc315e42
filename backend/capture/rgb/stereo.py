"""Dense depth for posed keyframes by multi-view stereo: a batched plane sweep in torch tensors.

For each reference keyframe, its best neighbours (many shared sparse points seen under a useful
triangulation angle) are warped onto fronto-parallel planes spread uniformly in inverse depth
over the range of the sparse points in its view. The photometric cost of each plane is 1 − ZNCC over
a small window (robust to exposure changes), computed with box filters so every pixel and plane
costs the same; per plane the two cheapest sources count (occlusions), the cost volume is aggregated
over a small neighbourhood, the cheapest plane wins and a parabola through its neighbours gives
sub-plane depth. Beside a farther surface, where the window straddles the edge, a pixel keeps its
depth only when a smaller window matched again there prefers it to the farther surface's depth.
Each depth must agree with the depth maps of enough nearby frames (forward-backward
reprojection) to be kept, and is finally averaged with its neighbours of about the same depth
(matching noise). The cost volume comes from the native CPU kernel
(``fire3d_native.plane_sweep_cost``, fused, no temporaries) or, on a GPU, from the same arithmetic in
torch; the rest is torch on either device.
"""

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from backend.capture.rgb.config import EstimateConfig

MAX_COST = 0.6
"""A winning plane with a larger cost (1 − ZNCC) than this is no match."""
KEEP_SOURCES = 2
"""Per plane and pixel, the cost is the mean of this many cheapest sources, however many there are: sources that
cannot see the pixel (occluded, out of view) do not veto it as long as two do. One alone lets through wrong
matches on weak texture (plain walls: AbsRel 0.05 -> 0.07); half of six would need three to see a near object."""
CONSISTENCY_VIEWS = 8
"""Each depth is checked against this many neighbour depth maps: the stereo sources, then the nearest other
frames (a check costs a twentieth of a sweep, and near objects leave the sources' views quickly)."""
CONSISTENT_PIXELS = 2.0
"""Forward-backward reprojection error (pixels at stereo size) for two depth maps to agree."""
CONSISTENT_DEPTH = 0.03
"""Relative depth difference for two depth maps to agree."""
EDGE_BAND = 0.5
"""Pixels (stereo size) within this many matching windows of a farther surface are suspect: a window that straddles
a depth edge takes the nearer surface's depth (foreground fattening), so an object's silhouette bleeds onto what is
behind it by up to half a window, and pixels on the edge itself get depths between the two (flying pixels). Dropping
them all also takes the true rim of the nearer surface (a part narrower than a window, a thin leg or a lamp's pole,
loses all its depth), so a suspect pixel keeps its depth where a smaller window decides for it
(:func:`nearer_surface_matches`)."""
EDGE_STEP = 0.1
"""Relative depth step that counts as an edge for :data:`EDGE_BAND`."""
RIM_WINDOW = 3
"""Side of the window that re-matches a suspect pixel (:data:`EDGE_BAND`): mostly on the pixel's own surface where
the sweep's (``stereo_window``, aggregated over 3 × 3) straddles the edge."""
RIM_MARGIN = 0.2
"""A suspect pixel keeps its depth when its own depth matches by this much better (1 − ZNCC) than the farther
surface's beside it. 0.1 let more fattening through (dev objects merged again: mean AP25 0.57), 0.3 recovered less
(object completeness 75 instead of 77 %)."""

SMOOTH_TOLERANCE = 0.05
"""Relative inverse-depth difference within which neighbours are averaged by :func:`smooth_depth`."""


@dataclass
class StereoView:
    """One posed keyframe at stereo size."""

    grey: torch.Tensor
    """(H, W) float32 grey levels 0-255."""
    K: torch.Tensor
    """(3, 3) float64 intrinsics at stereo size."""
    T_world_cam: torch.Tensor
    """(4, 4) float64 camera-to-world."""
    depth_range: tuple[float, float]
    """Nearest and farthest plane swept."""


def pick_device(name: str) -> torch.device:
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def choose_neighbours(centres: np.ndarray, points: np.ndarray, visible: list[np.ndarray], count: int,
                      best_angle_deg: float = 10.0, min_overlap: float = 0.25) -> list[list[int]]:
    """Per frame, the ``count`` nearest frames (camera centres) among those that see enough of its sparse
    points under a good angle.

    Each shared point scores ``min(angle / best_angle, 1)`` (tiny baselines triangulate badly); a frame
    qualifies with at least ``min_overlap`` of the best frame's score. Nearest first because the sparse points
    are mostly on far walls, which a frame across the room shares too, while near objects have few points
    and look alike only from close viewpoints. Frames without shared points fall back to the nearest centres.
    """
    n = len(centres)
    sets = [set(v.tolist()) for v in visible]
    out = []
    for r in range(n):
        scores = np.zeros(n)
        for s in range(n):
            if s == r:
                scores[s] = -np.inf
                continue
            shared = np.fromiter(sets[r] & sets[s], dtype=np.int64)
            if not len(shared):
                continue
            a = points[shared] - centres[r]
            b = points[shared] - centres[s]
            cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
            angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
            scores[s] = np.minimum(angle / best_angle_deg, 1.0).sum()
        distance = np.linalg.norm(centres - centres[r], axis=1)
        good = scores >= min_overlap * scores.max() if scores.max() > 0 else np.zeros(n, bool)
        order = np.lexsort((distance, ~good))
        out.append([int(s) for s in order if s != r and np.isfinite(scores[s])][:count])
    return out


def sweep_range(points: np.ndarray, observed: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, width: int,
                height: int) -> tuple[float, float]:
    """Nearest and farthest plane to sweep for one frame: 0.6 × the 2nd and 1.6 × the 98th percentile of the sparse
    depths in its view.

    The near end counts every sparse point inside the frame's view, not only those it observes: a near object
    often has few or no features matched in this very frame, while neighbouring frames triangulated points
    on it (anything in the view is at or behind the nearest surface, so this can only move the near end in).
    """
    cam = np.linalg.inv(T_world_cam)
    z_all = points @ cam[2, :3] + cam[2, 3]
    z_seen = z_all[observed] if len(observed) else np.zeros(0)
    z_seen = z_seen[z_seen > 0]
    if len(z_seen) < 5:
        return 0.3, 10.0
    front = z_all > 0.05 * np.median(z_seen)
    uvw = (points[front] @ cam[:3, :3].T + cam[:3, 3]) @ K.T
    u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
    in_view = uvw[:, 2][(u >= 0) & (u < width) & (v >= 0) & (v < height)]
    near = np.percentile(z_seen, 2)
    if len(in_view) >= 5:
        near = min(near, np.percentile(in_view, 2))
    return float(near) * 0.6, float(np.percentile(z_seen, 98)) * 1.6


def _box(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over a window × window neighbourhood of (B, C, H, W), same size (separable; edges averaged
    over the pixels inside the image)."""
    pad = window // 2
    x = F.avg_pool2d(x, (1, window), stride=1, padding=(0, pad), count_include_pad=False)
    return F.avg_pool2d(x, (window, 1), stride=1, padding=(pad, 0), count_include_pad=False)


def _rays(K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(3, H*W) camera rays with z = 1 for every pixel centre."""
    v, u = torch.meshgrid(torch.arange(h, dtype=K.dtype, device=K.device),
                          torch.arange(w, dtype=K.dtype, device=K.device), indexing="ij")
    pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=K.dtype, device=K.device)])
    return torch.linalg.inv(K) @ pix


def homographies(ref: StereoView, sources: list[StereoView], depths: torch.Tensor) -> torch.Tensor:
    """(S, D, 3, 3) maps of reference pixels onto each source for fronto-parallel planes z = depth."""
    k_inv = torch.linalg.inv(ref.K)
    normal = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64, device=depths.device)
    out = []
    for src in sources:
        rel = torch.linalg.inv(src.T_world_cam) @ ref.T_world_cam
        planar = rel[:3, :3][None] + rel[:3, 3][None, :, None] * normal[None, None, :] / depths[:, None, None]
        out.append(src.K[None] @ planar @ k_inv[None])
    return torch.stack(out)


def _cost_volume_torch(ref: StereoView, sources: list[StereoView], depths: torch.Tensor, window: int,
                       keep: int) -> torch.Tensor:
    """(D, H, W) best-``keep`` mean of the sources' 1 − ZNCC; the same arithmetic as the native kernel."""
    h, w = ref.grey.shape
    n_planes = len(depths)
    depths32 = depths.to(torch.float32)
    rays = _rays(ref.K, h, w)
    I_r = ref.grey[None, None]
    mu_r = _box(I_r, window)
    sd_r = (_box(I_r * I_r, window) - mu_r * mu_r).clamp_min(0).sqrt()
    costs = []
    for src in sources:
        rel = torch.linalg.inv(src.T_world_cam) @ ref.T_world_cam
        rotated = (src.K @ rel[:3, :3] @ rays).to(torch.float32)  # (3, HW)
        shift = (src.K @ rel[:3, 3:]).to(torch.float32)  # (3, 1)
        proj = rotated[None] * depths32[:, None, None] + shift[None]  # (D, 3, HW)
        z = proj[:, 2]
        uv = proj[:, :2] / z.clamp_min(1e-9)[:, None]
        gx = (uv[:, 0] + 0.5) / w * 2 - 1
        gy = (uv[:, 1] + 0.5) / h * 2 - 1
        inside = (z > 1e-6) & (gx.abs() <= 1) & (gy.abs() <= 1)
        grid = torch.stack([gx, gy], -1).reshape(1, n_planes * h, w, 2)
        warped = F.grid_sample(src.grey[None, None], grid, mode="bilinear", padding_mode="border",
                               align_corners=False).reshape(n_planes, 1, h, w)
        moments = _box(torch.cat([warped, warped * warped, warped * I_r], 1), window)
        mu_s = moments[:, :1]
        sd_s = (moments[:, 1:2] - mu_s * mu_s).clamp_min(0).sqrt()
        ncc = (moments[:, 2:] - mu_s * mu_r) / (sd_s * sd_r + 1e-3)
        cost = (1 - ncc).clamp(0, 2).reshape(n_planes, h, w)
        cost[~inside.reshape(n_planes, h, w)] = 2.0
        costs.append(cost)
    return torch.topk(torch.stack(costs), keep, dim=0, largest=False).values.mean(0)


def _native():
    try:
        import fire3d_native

        return fire3d_native if hasattr(fire3d_native, "plane_sweep_cost") else None
    except ImportError:
        return None


def cost_volume(ref: StereoView, sources: list[StereoView], depths: torch.Tensor, window: int,
                keep: int, threads: int | None = None) -> torch.Tensor:
    """The matching cost volume: the native CPU kernel for CPU tensors (when built), torch otherwise.

    ``threads``: OpenMP threads for the native kernel. It shares torch's OpenMP runtime, so while
    :func:`estimate_depth` holds torch at one thread the kernel would run on one core too (half the speed on two).
    """
    native = _native()
    if ref.grey.device.type == "cpu" and native is not None:
        H = homographies(ref, sources, depths).numpy()
        grey = torch.stack([s.grey for s in sources]).numpy()
        before = torch.get_num_threads()
        torch.set_num_threads(threads or before)
        try:
            return torch.from_numpy(native.plane_sweep_cost(ref.grey.numpy(), grey, H, window, keep))
        finally:
            torch.set_num_threads(before)
    return _cost_volume_torch(ref, sources, depths, window, keep)


def _aggregate(volume: torch.Tensor) -> torch.Tensor:
    """(D, H, W) costs averaged over each pixel's 3 × 3 neighbourhood (within the image), per plane."""
    if volume.device.type != "cpu":
        return _box(volume[:, None], 3)[:, 0]
    # Sums of shifted slices of the (D, H, W) array as it is: no transposes to and from an image layout.
    cost = np.pad(volume.numpy(), ((0, 0), (1, 1), (1, 1)))
    rows = cost[:, :-2] + cost[:, 1:-1] + cost[:, 2:]
    total = rows[:, :, :-2] + rows[:, :, 1:-1] + rows[:, :, 2:]
    h, w = volume.shape[1:]
    count = np.pad(np.ones((h, w), np.float32), 1)
    count = count[:-2] + count[1:-1] + count[2:]
    count = count[:, :-2] + count[:, 1:-1] + count[:, 2:]
    return torch.from_numpy(total / count)


def sweep(ref: StereoView, sources: list[StereoView], config: EstimateConfig,
          threads: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(depth, cost) of ``ref`` at stereo size from ``sources``; depth 0 where nothing matched, and beside a farther
    surface (:data:`EDGE_BAND`) unless :func:`nearer_surface_matches` keeps it. ``threads``: see :func:`cost_volume`."""
    window = config.stereo_window | 1
    n_planes = config.stereo_depths
    near, far = ref.depth_range
    inv = torch.linspace(1.0 / near, 1.0 / far, n_planes, dtype=torch.float64, device=ref.grey.device)
    best = _aggregate(cost_volume(ref, sources, 1.0 / inv, window, min(KEEP_SOURCES, len(sources)), threads))

    I_r = ref.grey[None, None]
    mu_r = _box(I_r, window)
    sd_r = (_box(I_r * I_r, window) - mu_r * mu_r).clamp_min(0).sqrt()[0, 0]
    cost, index = best.min(0)
    lo = (index - 1).clamp(0, n_planes - 1)
    hi = (index + 1).clamp(0, n_planes - 1)
    c_lo = best.gather(0, lo[None])[0]
    c_hi = best.gather(0, hi[None])[0]
    denom = c_lo - 2 * cost + c_hi
    offset = torch.where((denom > 1e-6) & (index > 0) & (index < n_planes - 1),
                         0.5 * (c_lo - c_hi) / denom.clamp_min(1e-6), torch.zeros_like(cost)).clamp(-0.5, 0.5)
    step = (inv[-1] - inv[0]) / max(n_planes - 1, 1)
    inv_depth = inv[0] + (index.to(torch.float64) + offset.to(torch.float64)) * step
    depth = (1.0 / inv_depth).to(torch.float32)
    valid = (cost < MAX_COST) & (sd_r >= config.min_texture) & (index > 0) & (index < n_planes - 1)
    depth = torch.where(valid, depth, torch.zeros_like(depth))
    edge, farther = near_side_of_edge(depth, int(EDGE_BAND * window))
    edge &= ~nearer_surface_matches(ref, sources, depth, farther, edge, min(KEEP_SOURCES, len(sources)))
    return torch.where(edge, torch.zeros_like(depth), depth), cost


def nearer_surface_matches(ref: StereoView, sources: list[StereoView], depth: torch.Tensor, farther: torch.Tensor,
                           where: torch.Tensor, keep: int) -> torch.Tensor:
    """(H, W) bool, at pixels ``where`` (beside a farther surface): a :data:`RIM_WINDOW` window centred on the pixel
    matches its own depth well, and better by :data:`RIM_MARGIN` than the ``farther`` depth beside it.

    Both depths are tried as fronto-parallel patches, as in the sweep, with the mean of the ``keep`` cheapest sources
    each. On the nearer surface's true rim the small window lies mostly on that surface; on a fattened pixel, mostly
    on the farther one. Only the suspect pixels are matched again, so this costs a small share of a sweep.
    """
    out = torch.zeros_like(where)
    v, u = torch.nonzero(where, as_tuple=True)
    if not len(v):
        return out
    h, w = ref.grey.shape
    r = RIM_WINDOW // 2
    offsets = torch.arange(-r, r + 1, device=v.device)
    dv, du = torch.meshgrid(offsets, offsets, indexing="ij")
    pv = (v[:, None] + dv.reshape(1, -1)).clamp(0, h - 1)  # (N, window²) neighbourhoods, clamped at the border
    pu = (u[:, None] + du.reshape(1, -1)).clamp(0, w - 1)
    ref_patch = ref.grey[pv, pu]
    ref_patch = ref_patch - ref_patch.mean(1, keepdim=True)
    ref_sd = ref_patch.pow(2).mean(1).sqrt()
    pix = torch.stack([pu, pv, torch.ones_like(pu)]).to(torch.float64)
    rays = torch.einsum("ij,jnk->ink", torch.linalg.inv(ref.K), pix)  # (3, N, window²), z = 1
    centre = r * RIM_WINDOW + r
    projections = []  # per source, (3, 3) and (3,): reference camera coordinates to its pixels (times depth)
    for src in sources:
        rel = torch.linalg.inv(src.T_world_cam) @ ref.T_world_cam
        projections.append((src.K @ rel[:3, :3], src.K @ rel[:3, 3]))
    costs = []
    for z in (depth[v, u], farther[v, u]):
        points = rays * z.to(torch.float64)[None, :, None]
        per_source = []
        for src, (M, t) in zip(sources, projections, strict=True):
            q = torch.einsum("ij,jnk->ink", M, points) + t[:, None, None]
            qz = q[2].clamp_min(1e-9)
            gx = (q[0] / qz + 0.5) / w * 2 - 1
            gy = (q[1] / qz + 0.5) / h * 2 - 1
            inside = (q[2, :, centre] > 1e-6) & (gx[:, centre].abs() <= 1) & (gy[:, centre].abs() <= 1)
            patch = F.grid_sample(src.grey[None, None], torch.stack([gx, gy], -1).to(torch.float32)[None],
                                  mode="bilinear", padding_mode="border", align_corners=False)[0, 0]
            patch = patch - patch.mean(1, keepdim=True)
            ncc = (patch * ref_patch).mean(1) / (patch.pow(2).mean(1).sqrt() * ref_sd + 1e-3)
            per_source.append(torch.where(inside, (1 - ncc).clamp(0, 2), torch.full_like(ncc, 2.0)))
        costs.append(torch.topk(torch.stack(per_source), keep, dim=0, largest=False).values.mean(0))
    out[v, u] = (costs[0] < costs[1] - RIM_MARGIN) & (costs[0] < MAX_COST)
    return out


def near_side_of_edge(depth: torch.Tensor, band: int, step: float = EDGE_STEP) -> tuple[torch.Tensor, torch.Tensor]:
    """(H, W) bool: pixels with a depth that have a farther one (by more than ``step`` relative) within ``band``
    pixels (see :data:`EDGE_BAND`), and (H, W) the farthest depth within ``band`` pixels."""
    farthest = F.max_pool2d(depth[None, None], 2 * band + 1, stride=1, padding=band)[0, 0]
    return (depth > 0) & (farthest > depth * (1 + step)), farthest


def consistent_views(r: int, depth: list[torch.Tensor], views: list[StereoView],
                     neighbours: list[int]) -> torch.Tensor:
    """Per pixel of frame ``r``, how many neighbour depth maps agree with its depth."""
    ref = views[r]
    h, w = depth[r].shape
    d = depth[r].reshape(-1).to(torch.float64)
    rays = _rays(ref.K, h, w)
    world = ref.T_world_cam[:3, :3] @ (rays * d) + ref.T_world_cam[:3, 3:]
    count = torch.zeros(h * w, dtype=torch.int32, device=d.device)
    for s in neighbours:
        src = views[s]
        cam = torch.linalg.inv(src.T_world_cam)
        p = src.K @ (cam[:3, :3] @ world + cam[:3, 3:])
        z = p[2]
        u = torch.round(p[0] / z.clamp_min(1e-9)).long()
        v = torch.round(p[1] / z.clamp_min(1e-9)).long()
        inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ds = torch.zeros_like(d)
        ds[inside] = depth[s].reshape(-1)[(v * w + u)[inside]].to(torch.float64)
        # Back from the source's own depth into the reference: where does it land, how deep?
        back_world = src.T_world_cam[:3, :3] @ (torch.linalg.inv(src.K) @ torch.stack(
            [u.to(d.dtype), v.to(d.dtype), torch.ones_like(d)]) * ds) + src.T_world_cam[:3, 3:]
        ref_inv = torch.linalg.inv(ref.T_world_cam)
        q = ref.K @ (ref_inv[:3, :3] @ back_world + ref_inv[:3, 3:])
        qz = q[2].clamp_min(1e-9)
        pix_err = torch.hypot(q[0] / qz - rays[0] * ref.K[0, 0] - ref.K[0, 2], q[1] / qz - rays[1] * ref.K[1, 1]
                              - ref.K[1, 2])
        agree = inside & (ds > 0) & (d > 0) & (pix_err < CONSISTENT_PIXELS) & (
            (q[2] - d).abs() < CONSISTENT_DEPTH * d)
        count += agree.to(torch.int32)
    return count.reshape(h, w)


def consistency_neighbours(views: list[StereoView], neighbours: list[list[int]], count: int) -> list[list[int]]:
    """Per frame, its stereo sources followed by the nearest other frames (camera centres), ``count`` in all."""
    centres = np.stack([v.T_world_cam[:3, 3].cpu().numpy() for v in views])
    out = []
    for r, chosen in enumerate(neighbours):
        distance = np.linalg.norm(centres - centres[r], axis=1)
        others = [int(s) for s in np.argsort(distance, kind="stable") if s != r and s not in chosen]
        out.append(list(chosen) + others[:max(count - len(chosen), 0)])
    return out


def estimate_depth(views: list[StereoView], neighbours: list[list[int]], config: EstimateConfig,
                   progress=None) -> list[np.ndarray]:
    """Filtered depth maps (stereo size, float32 metres in the views' units, 0 = none) for all views."""
    threads = torch.get_num_threads()
    if views and views[0].grey.device.type == "cpu":
        # The cost volume is the native kernel's (given back all threads while it runs); the rest are small tensor
        # operations that threads do not speed up and that spin-wait for minutes on a busy machine.
        torch.set_num_threads(1)
    try:
        return _estimate_depth(views, neighbours, config, progress, threads)
    finally:
        torch.set_num_threads(threads)


def _estimate_depth(views, neighbours, config, progress, threads: int) -> list[np.ndarray]:
    raw, costs = [], []
    with torch.no_grad():
        for r, view in enumerate(views):
            depth, cost = sweep(view, [views[s] for s in neighbours[r]], config, threads)
            raw.append(depth)
            costs.append(cost)
            if progress is not None:
                progress(r + 1, len(views))
        out = []
        checks = consistency_neighbours(views, neighbours, CONSISTENCY_VIEWS)
        for r in range(len(views)):
            if config.min_consistent_views > 0:
                agree = consistent_views(r, raw, views, checks[r])
                need = min(config.min_consistent_views, len(checks[r]))
                # A sure match (low cost) needs one confirming neighbour only: an object seen by few views.
                keep = (agree >= need) | ((agree >= 1) & (costs[r] < config.strong_match_cost))
                kept = torch.where(keep, raw[r], torch.zeros_like(raw[r]))
            else:
                kept = raw[r]
            out.append(smooth_depth(kept, config.smooth_radius).cpu().numpy())
    return out


def smooth_depth(depth: torch.Tensor, radius: int, tolerance: float = SMOOTH_TOLERANCE) -> torch.Tensor:
    """(H, W) depth with each pixel's inverse depth replaced by the mean over the (2 radius + 1)² pixels around it
    whose inverse depth is within ``tolerance`` (relative) of its own; pixels without depth stay without.

    Matching noise comes in blobs about a window wide, a few per cent of the depth (a far wall scatters by
    ±10 cm). Inverse depth is affine in the pixel coordinates on any plane, so a mean over a symmetric window
    keeps walls, floors and slanted table tops where they are; the tolerance keeps depth edges sharp."""
    if radius <= 0:
        return depth
    inv = torch.where(depth > 0, 1 / depth.clamp_min(1e-9), torch.zeros_like(depth))
    h, w = depth.shape
    patches = F.unfold(inv[None, None], 2 * radius + 1, padding=radius)[0]  # ((2r + 1)², H*W)
    centre = inv.reshape(1, -1)
    near = (patches > 0) & ((patches - centre).abs() < tolerance * centre)
    mean = ((patches * near).sum(0) / near.sum(0).clamp_min(1)).reshape(h, w)
    return torch.where(depth > 0, 1 / mean.clamp_min(1e-9), torch.zeros_like(depth))
