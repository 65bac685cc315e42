"""UV atlases for reconstructed meshes.

``box_charts`` is our own unwrapper: faces are grouped by their dominant axis direction (six
projection directions), each edge-connected group becomes a chart projected onto its axis
plane (no distortion beyond the projection angle, never more than 55°), and charts are shelf-
packed into the square atlas at one texel density with padding between them. On the 5,000-face
meshes of a scene it takes milliseconds per object, where xatlas takes seconds (the paper's
single largest per-object cost); ``xatlas_charts`` is kept for comparison and for meshes that
want fewer seams (``MeshingConfig.uv_method``).
"""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def _face_charts(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chart id per face and the projection axis (0, 1, 2) of each chart."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)
    label = axis * 2 + (normal[np.arange(len(faces)), axis] < 0)

    # Faces sharing an edge and a label belong to one chart.
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face_of_edge = np.repeat(np.arange(len(faces)), 3)
    key = edges[:, 0].astype(np.int64) * len(vertices) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    k = key[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    a, b = face_of_edge[order[same]], face_of_edge[order[same + 1]]
    keep = label[a] == label[b]
    graph = coo_matrix((np.ones(keep.sum()), (a[keep], b[keep])), shape=(len(faces), len(faces)))
    _, chart = connected_components(graph, directed=False)
    chart_axis = np.zeros(chart.max() + 1 if len(chart) else 0, np.int64)
    chart_axis[chart] = axis
    return chart, chart_axis


def _shelf_pack(sizes: np.ndarray, atlas: int, padding: int) -> np.ndarray | None:
    """Top-left texel of each (w, h) box, shelf-packed into ``atlas``², or None if they do not fit."""
    order = np.argsort(-sizes[:, 1], kind="stable").tolist()
    boxes = (sizes + 2 * padding).tolist()  # plain ints: this loop runs a few times per mesh
    pos = [(0, 0)] * len(boxes)
    x = y = shelf = 0
    for i in order:
        w, h = boxes[i]
        if x + w > atlas:
            x, y = 0, y + shelf
            shelf = 0
        if w > atlas or y + h > atlas:
            return None
        pos[i] = (x + padding, y + padding)
        x += w
        shelf = max(shelf, h)
    return np.array(pos, dtype=sizes.dtype).reshape(-1, 2)


HIDDEN_DENSITY = 1 / 16
"""Texel density of charts no camera can see, relative to the others: they only ever hold the
fallback colour, so they keep a token share of the atlas."""


def box_charts(vertices: np.ndarray, faces: np.ndarray, atlas_size: int, padding: int = 3,
               texel_m: float | None = None, min_atlas: int = 128, hidden: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Unwrap a mesh into axis-projected charts.

    Returns ``(vertex_map (V',), faces (F, 3), uvs (V', 2), atlas edge)``: new vertex ``i`` is a
    copy of input vertex ``vertex_map[i]`` (vertices on chart borders are split), UVs follow glTF
    (0, 0 top-left, v down). With ``texel_m`` the atlas is the smallest power of two from
    ``min_atlas`` up to ``atlas_size`` whose texels are at most ``texel_m`` metres on the surface,
    and the charts keep that density (finer texels would hold no detail the capture has; the rest
    of the atlas stays empty, with nothing to bake) unless even ``atlas_size`` is too coarse;
    without it, the charts fill ``atlas_size``. ``hidden``: per face, whether no camera can see it
    (a room shell's outside); charts of hidden faces only are packed at ``HIDDEN_DENSITY``.
    """
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    chart, chart_axis = _face_charts(vertices, faces)
    n_charts = len(chart_axis)

    # One vertex per (chart, input vertex) pair.
    corner_chart = np.repeat(chart, 3)
    corner_key = corner_chart * len(vertices) + faces.reshape(-1)
    keys, new_index = np.unique(corner_key, return_inverse=True)
    vertex_map = keys % len(vertices)
    vertex_chart = keys // len(vertices)
    new_faces = new_index.reshape(-1, 3)

    # Project onto the chart's axis plane (the two other axes).
    other = np.array([[1, 2], [0, 2], [0, 1]])[chart_axis[vertex_chart]]
    p = vertices[vertex_map]
    coords = np.take_along_axis(p, other, axis=1)
    # np.unique sorted the keys, so each chart's vertices are one run: reduce the runs (ufunc.at is slow).
    starts = np.searchsorted(vertex_chart, np.arange(n_charts))
    lo = np.minimum.reduceat(coords, starts, axis=0)
    hi = np.maximum.reduceat(coords, starts, axis=0)
    # Charts are packed at scale x the atlas's texel density.
    scale = np.ones(n_charts)
    if hidden is not None:
        chart_hidden = np.ones(n_charts, bool)
        np.logical_and.at(chart_hidden, chart, np.asarray(hidden, bool))
        scale[chart_hidden] = HIDDEN_DENSITY
    extent = (hi - lo) * scale[:, None]

    edge = atlas_size
    if texel_m is not None:
        edge = _edge_for(np.sqrt(np.sum((extent + 1e-9).prod(axis=1)) / 0.8) / texel_m, min_atlas, atlas_size)
    max_density = np.inf if texel_m is None else 1.0 / texel_m
    while True:
        packed = _pack_charts(extent, edge, padding, max_density)
        if packed is not None and (edge >= atlas_size or texel_m is None or packed[0] * texel_m >= 1.0 - 1e-9):
            break
        # Too coarse at the first guess, or too many charts for their padding: a larger atlas (past
        # atlas_size only when the charts cannot fit in it at all).
        edge *= 2
    density, pos = packed
    uv = (pos[vertex_chart] + (coords - lo[vertex_chart]) * (density * scale[vertex_chart, None]) + 0.5) / edge
    return vertex_map.astype(np.int64), new_faces.astype(np.int32), uv.astype(np.float32), int(edge)


def _edge_for(texels: float, low: int, high: int) -> int:
    """The smallest power of two of at least ``texels``, within [low, high]."""
    return int(min(high, max(low, 2 ** int(np.ceil(np.log2(max(texels, 1.0)))))))


def _pack_charts(extent: np.ndarray, atlas_size: int, padding: int,
                 max_density: float = np.inf) -> tuple[float, np.ndarray] | None:
    """The largest texel density (texels per metre, at most ``max_density``) at which charts of ``extent``
    fit, and their top-left texels; None when they cannot fit at any density (each chart takes a texel
    and its padding)."""
    if len(extent) * (1 + 2 * padding) ** 2 > atlas_size**2:
        return None
    usable = atlas_size - 2 * padding
    density = np.sqrt(0.8 * atlas_size**2 / max(np.sum((extent + 1e-9).prod(axis=1)), 1e-12))
    density = min(density, usable / max(extent.max(), 1e-9), max_density)
    while True:
        sizes = np.ceil(extent * density).astype(np.int64) + 1
        pos = _shelf_pack(sizes, atlas_size, padding)
        if pos is not None:
            return float(density), pos
        if np.all(sizes <= 2):
            return None  # the charts are as small as they get and still do not fit
        density *= 0.93


def xatlas_charts(vertices: np.ndarray, faces: np.ndarray, atlas_size: int, padding: int = 3,
                  texel_m: float | None = None, min_atlas: int = 128, hidden: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The same outputs as :func:`box_charts`, unwrapped by xatlas (slower, fewer seams); with
    ``texel_m`` the atlas edge is estimated from the surface area. xatlas packs every chart at one
    density and fills the atlas, so ``hidden`` is ignored."""
    import xatlas

    if texel_m is not None:
        tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        atlas_size = _edge_for(np.sqrt(area / 0.6) / texel_m, min_atlas, atlas_size)  # its charts fill ~60 %

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = atlas_size
    pack.padding = padding
    atlas.generate(xatlas.ChartOptions(), pack)
    vmapping, indices, uvs = atlas[0]
    return vmapping.astype(np.int64), indices.astype(np.int32), uvs.astype(np.float32), int(atlas_size)
