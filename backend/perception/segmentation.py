"""Split the non-structure points into object segments.

A neighbourhood graph over the points is cut wherever two surfaces meet concavely (a mug's side
meeting the table top, a box standing against another) or the colour changes sharply; what stays
connected is a segment. Convex and flat connections are kept, so one object's faces stay
together. Small fragments join the segment they touch most, or are dropped as floating noise.
"""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from backend.perception.config import PerceptionConfig


def neighbour_edges(points: np.ndarray, radius: float) -> np.ndarray:
    """(E, 2) index pairs of points closer than ``radius``."""
    if len(points) < 2:
        return np.zeros((0, 2), np.int64)
    return cKDTree(points).query_pairs(radius, output_type="ndarray")


def concavity(points: np.ndarray, normals: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per edge: (n_i − n_j)·(p_i − p_j)/|p_i − p_j|; negative where the surfaces meet in a valley."""
    i, j = edges[:, 0], edges[:, 1]
    d = points[i] - points[j]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.einsum("ij,ij->i", normals[i] - normals[j], d)


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    graph = coo_matrix((np.ones(len(edges), bool), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def absorb_fragments(labels: np.ndarray, edges: np.ndarray, min_points: int) -> np.ndarray:
    """Give each segment smaller than ``min_points`` to the large segment it shares most edges with;
    drop it (label −1) when it touches none."""
    labels = labels.copy()
    sizes = np.bincount(labels[labels >= 0], minlength=labels.max() + 1) if len(labels) else np.zeros(0, int)
    small = sizes < min_points
    if not small.any():
        return labels
    a, b = labels[edges[:, 0]], labels[edges[:, 1]]
    cross = a != b
    a, b = np.concatenate([a[cross], b[cross]]), np.concatenate([b[cross], a[cross]])
    keep = small[a] & ~small[b]
    a, b = a[keep], b[keep]
    target = np.full(len(sizes), -1)
    if len(a):
        pair, count = np.unique(a * len(sizes) + b, return_counts=True)
        src, dst = pair // len(sizes), pair % len(sizes)
        order = np.lexsort((-count, src))
        src, dst = src[order], dst[order]
        first = np.r_[True, src[1:] != src[:-1]]
        target[src[first]] = dst[first]
    target[~small] = np.nonzero(~small)[0]
    return target[labels]


def segment_objects(points: np.ndarray, normals: np.ndarray, colors: np.ndarray,
                    config: PerceptionConfig, edges: np.ndarray | None = None) -> np.ndarray:
    """Segment label per point (−1 = noise). ``edges``: the points' :func:`neighbour_edges` at
    ``config.neighbour_radius_voxels`` voxels, when the caller has them already."""
    n = len(points)
    if n == 0:
        return np.zeros(0, int)
    if edges is None:
        edges = neighbour_edges(points, config.neighbour_radius_voxels * config.voxel_size)
    convexity = concavity(points, normals, edges)
    colour_step = np.linalg.norm(colors[edges[:, 0]] - colors[edges[:, 1]], axis=1)
    cut = (convexity < -config.concavity_cut) | (colour_step > config.color_cut)
    # Voxels on a crease average both surfaces and would bridge them; a softer test marks
    # them as boundary, the interiors are connected without them, and each boundary point
    # then joins the interior it is nearest to in position and colour.
    soft = (convexity < -config.concavity_cut / 2) | (colour_step > config.color_cut / 2)
    boundary = np.zeros(n, bool)
    boundary[edges[soft].ravel()] = True
    inner = ~boundary[edges[:, 0]] & ~boundary[edges[:, 1]] & ~cut
    labels = _components(n, edges[inner])
    interior = np.nonzero(~boundary)[0]
    if len(interior) and boundary.any():
        feature = np.hstack([points, config.voxel_size * 5 * colors])
        _, nearest = cKDTree(feature[interior]).query(feature[boundary])
        labels[boundary] = labels[interior[nearest]]
    labels = absorb_fragments(labels, edges, config.min_segment_points)
    return drop_small(labels, config.min_segment_points)  # what is still tiny is floating noise


def drop_small(labels: np.ndarray, min_points: int) -> np.ndarray:
    """Label −1 for segments with fewer than ``min_points`` points; the rest renumbered 0, 1, ..."""
    labels = labels.copy()
    kept = labels >= 0
    if kept.any():
        sizes = np.bincount(labels[kept])
        labels[kept & (sizes[np.maximum(labels, 0)] < min_points)] = -1
        kept = labels >= 0
        _, labels[kept] = np.unique(labels[kept], return_inverse=True)
    return labels
