"""Native kernels: manifold surface nets and texture baking (fire3d_native)."""

import numpy as np
import pytest

fn = pytest.importorskip("fire3d_native", reason="native module not built (run scripts/setup.sh)")
trimesh = pytest.importorskip("trimesh")
from scipy.ndimage import gaussian_filter  # noqa: E402
from scipy.sparse import coo_matrix  # noqa: E402
from scipy.sparse.csgraph import connected_components  # noqa: E402

from backend.geometry import look_at  # noqa: E402

# ---- shapes -------------------------------------------------------------------------------------

def grid_points(shape):
    return np.stack(np.meshgrid(*[np.arange(n, dtype=np.float64) for n in shape], indexing="ij"), axis=-1)


def sphere_sdf(shape, centre, radius):
    return (np.linalg.norm(grid_points(shape) - centre, axis=-1) - radius).astype(np.float32)


def torus_sdf(shape, centre, major, minor):
    p = grid_points(shape) - centre
    q = np.stack([np.hypot(p[..., 0], p[..., 1]) - major, p[..., 2]], axis=-1)
    return (np.linalg.norm(q, axis=-1) - minor).astype(np.float32)


def blob_sdf(seed, n=24):
    field = gaussian_filter(np.random.default_rng(seed).standard_normal((n, n, n)), 1.5)
    return (field / field.std() - 0.4).astype(np.float32)


def thin_plate_sdf(n=24):
    """A tilted slab thinner than a voxel: full of diagonal (ambiguous) sign patterns."""
    p = grid_points((n, n, n)) - n / 2
    normal = np.array([1.0, 0.7, 0.4]) / np.linalg.norm([1.0, 0.7, 0.4])
    slab = np.abs(p @ normal) - 0.35
    box = np.max(np.abs(p), axis=-1) - n / 2 + 3
    return np.maximum(slab, box).astype(np.float32)


def touching_blobs_sdf(n=28):
    a = sphere_sdf((n, n, n), np.array([9.0, 14.0, 14.0]), 5.0)
    b = sphere_sdf((n, n, n), np.array([19.0, 14.0, 14.0]), 5.0)
    diagonal = sphere_sdf((n, n, n), np.array([14.0, 5.0, 5.0]), 0.6)  # touches nothing, tiny
    return np.minimum(np.minimum(a, b), diagonal)


def single_voxel_sdf():
    grid = np.full((5, 5, 5), 0.5, np.float32)
    grid[2, 2, 2] = -0.5
    return grid


def random_occupancy_sdf(seed=3, n=16):
    """Salt-and-pepper occupancy: the worst case for ambiguous configurations."""
    occupied = np.random.default_rng(seed).random((n, n, n)) < 0.3
    return np.where(occupied, -0.5, 0.5).astype(np.float32)


SHAPES = {
    "blob0": lambda: blob_sdf(0),
    "blob1": lambda: blob_sdf(1),
    "thin_plate": thin_plate_sdf,
    "touching_blobs": touching_blobs_sdf,
    "single_voxel": single_voxel_sdf,
    "torus": lambda: torus_sdf((32, 32, 16), np.array([15.5, 15.8, 7.6]), 9.0, 3.0),
    "random_occupancy": random_occupancy_sdf,
}


def vertex_manifold(faces):
    """Every used vertex's faces form a single fan (one connected component around the vertex)."""
    n_faces = len(faces)
    incidence = np.arange(3 * n_faces).reshape(n_faces, 3)  # node per (face, corner)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    corners = np.concatenate([incidence[:, [0, 1]], incidence[:, [1, 2]], incidence[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, corners, edges = key[order], corners[order], edges[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    i = np.flatnonzero(same)
    # two faces sharing an edge: link their incidences of each of the edge's two vertices
    c1, c2, e1, e2 = corners[i], corners[i + 1], edges[i], edges[i + 1]
    match_first = np.where(e1[:, 0] == e2[:, 0], c2[:, 0], c2[:, 1])
    match_second = np.where(e1[:, 1] == e2[:, 1], c2[:, 1], c2[:, 0])
    rows = np.concatenate([c1[:, 0], c1[:, 1]])
    cols = np.concatenate([match_first, match_second])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * n_faces, 3 * n_faces))
    n_components, _ = connected_components(graph, directed=False)
    return n_components == len(np.unique(faces))


def assert_closed_manifold(mesh, name):
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert len(mesh.faces) > 0, name
    assert tm.is_watertight, f"{name}: not watertight"
    assert tm.is_winding_consistent, f"{name}: winding not consistent"
    assert tm.volume > 0, f"{name}: normals point inwards (volume {tm.volume})"
    assert vertex_manifold(mesh.faces), f"{name}: non-manifold vertex"
    assert len(np.unique(np.sort(mesh.faces, axis=1), axis=0)) == len(mesh.faces), f"{name}: duplicate faces"


# ---- meshing ------------------------------------------------------------------------------------

def test_meshes_are_closed_manifold_and_outward():
    grids = [make() for make in SHAPES.values()]
    meshes = fn.mesh_sdf(grids, np.zeros((len(grids), 3)), 1.0, device="cpu")
    for name, mesh in zip(SHAPES, meshes):
        assert_closed_manifold(mesh, name)


def test_sphere_within_half_a_voxel():
    voxel = 0.02
    centre = np.array([19.3, 20.1, 18.7])
    grid = sphere_sdf((40, 40, 40), centre, 14.2) * voxel  # metres
    origin = np.array([1.0, -2.0, 0.5])
    (mesh,) = fn.mesh_sdf([grid], origin[None], voxel, device="cpu")
    distance = np.linalg.norm(mesh.vertices - (origin + centre * voxel), axis=1) - 14.2 * voxel
    assert np.abs(distance).max() < 0.5 * voxel
    area_mean = np.abs(distance).mean()
    assert area_mean < 0.1 * voxel


def test_batched_equals_one_at_a_time():
    grids = [blob_sdf(5, 20), torus_sdf((32, 28, 24), np.array([15.0, 13.5, 11.2]), 8.0, 3.0), single_voxel_sdf()]
    origins = np.array([[0, 0, 0], [1, 2, 3], [-1, 0, 0.5]], np.float32)
    sizes = np.array([0.05, 0.02, 0.1], np.float32)
    progress = fn.Progress()
    batched = fn.mesh_sdf(grids, origins, sizes, device="cpu", progress=progress)
    assert (progress.done, progress.total) == (3, 3)
    for b in range(3):
        (alone,) = fn.mesh_sdf([grids[b]], origins[b : b + 1], sizes[b : b + 1], device="cpu")
        assert batched[b].vertices.tobytes() == alone.vertices.tobytes()
        assert batched[b].faces.tobytes() == alone.faces.tobytes()


def test_sparse_band_matches_dense():
    dense = torus_sdf((30, 30, 14), np.array([14.6, 15.2, 6.9]), 8.5, 3.2)
    keep = dense < 3.0  # inside voxels and a 3-voxel band outside
    xyz = np.argwhere(keep)
    coords = np.concatenate([np.ones((len(xyz), 1), np.int64), xyz], axis=1)  # object 1; object 0 is empty
    origins = np.array([[0, 0, 0], [0.5, -0.25, 0.0]], np.float32)
    meshes = fn.mesh_sparse_sdf(coords, dense[keep], origins, 0.03, device="cpu")
    (reference,) = fn.mesh_sdf([dense], origins[1:], 0.03, device="cpu")
    assert len(meshes[0].faces) == 0
    np.testing.assert_array_equal(meshes[1].faces, reference.faces)
    np.testing.assert_allclose(meshes[1].vertices, reference.vertices, atol=1e-5)


def test_cuda_request_without_cuda_is_a_clear_error():
    if fn.cuda_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(fn.DeviceError, match="CUDA"):
        fn.mesh_sdf([single_voxel_sdf()], np.zeros((1, 3)), 1.0, device="cuda")
    assert fn.resolve_device("auto") == "cpu"


# ---- decimation ---------------------------------------------------------------------------------

def test_decimation_keeps_meshes_closed_manifold_within_budget():
    meshes = fn.mesh_sdf([make() for make in SHAPES.values()], np.zeros((len(SHAPES), 3)), 1.0, device="cpu")
    budgets = [max(len(m.faces) // 4, 50) for m in meshes]
    for name, mesh, budget, small in zip(SHAPES, meshes, budgets, fn.decimate(meshes, budgets)):
        assert_closed_manifold(small, f"{name} decimated")
        assert len(small.faces) <= len(mesh.faces), name
        if name not in ("single_voxel", "random_occupancy"):  # tiny pieces cannot lose a quarter each
            assert len(small.faces) <= budget, name


def test_decimated_sphere_stays_on_its_surface():
    centre, radius = np.array([15.5, 15.2, 14.8]), 11.0
    (mesh,) = fn.mesh_sdf([sphere_sdf((32, 32, 32), centre, radius)], np.zeros((1, 3)), 1.0, device="cpu")
    (small,) = fn.decimate([mesh], 600)
    assert len(mesh.faces) > 3000 and len(small.faces) <= 600
    r = np.linalg.norm(small.vertices - centre, axis=1)
    assert np.abs(r - radius).max() < 0.35  # voxels
    volume = trimesh.Trimesh(small.vertices, small.faces, process=False).volume
    assert abs(volume / (4 / 3 * np.pi * radius**3) - 1) < 0.03


def test_decimation_batched_equals_one_at_a_time():
    meshes = fn.mesh_sdf([blob_sdf(0), blob_sdf(1), torus_sdf((32, 32, 16), np.array([15.5, 15.8, 7.6]), 9.0, 3.0)],
                         np.zeros((3, 3)), 1.0, device="cpu")
    batched = fn.decimate(meshes, [300, 500, 400])
    for mesh, budget, got in zip(meshes, [300, 500, 400], batched):
        (alone,) = fn.decimate([mesh], budget)
        assert got.vertices.tobytes() == alone.vertices.tobytes() and got.faces.tobytes() == alone.faces.tobytes()


# ---- baking -------------------------------------------------------------------------------------

W, H = 160, 120
K = np.array([[140.0, 0, W / 2 - 0.5], [0, 140.0, H / 2 - 0.5], [0, 0, 1]])



def cameras_above(n=8, radius=1.4, height=1.3):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([look_at(np.array([radius * np.cos(a), radius * np.sin(a), height]), (0, 0, 0.3)) for a in angles])


def plane_colour(x, y):
    """Smooth colour pattern of the plane, sRGB in [0, 1]."""
    return np.stack([0.5 + 0.35 * np.sin(4 * np.pi * x), 0.5 + 0.35 * np.cos(3 * np.pi * y),
                     0.5 + 0.3 * np.sin(2 * np.pi * (x + y))], axis=-1)


PLANE_HEIGHT = 0.3
BOX_CENTRE = np.array([0.0, 0.0, 0.3])
BOX_HALF = 0.2
BOX_COLOURS = np.array([[200, 60, 60], [60, 200, 60], [60, 60, 200], [200, 200, 60], [60, 200, 200], [200, 60, 200]])


def pixel_rays(poses):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], axis=-1)
    dirs = np.einsum("nij,hwj->nhwi", poses[:, :3, :3], rays_cam)  # z-depth t along these
    return poses[:, None, None, :3, 3], dirs


def render_plane(poses):
    """Frames of the patterned square z = PLANE_HEIGHT, |x|, |y| <= 0.5 (world), nothing else."""
    origin, dirs = pixel_rays(poses)
    t = (PLANE_HEIGHT - origin[..., 2]) / dirs[..., 2]
    hit = origin + t[..., None] * dirs
    on = (t > 0) & (np.abs(hit[..., 0]) <= 0.5) & (np.abs(hit[..., 1]) <= 0.5)
    rgb = np.where(on[..., None], np.round(plane_colour(hit[..., 0], hit[..., 1]) * 255), 0).astype(np.uint8)
    depth = np.where(on, t, 0).astype(np.float32)
    return rgb, depth


def render_box(poses):
    """Frames of the axis-aligned box, one colour per face (order -x +x -y +y -z +z)."""
    origin, dirs = pixel_rays(poses)
    lo, hi = BOX_CENTRE - BOX_HALF, BOX_CENTRE + BOX_HALF
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / dirs, (hi - origin) / dirs
    t_near = np.max(np.minimum(t1, t2), axis=-1)
    t_far = np.min(np.maximum(t1, t2), axis=-1)
    on = (t_near <= t_far) & (t_near > 0)
    hit = origin + t_near[..., None] * dirs
    rel = (hit - BOX_CENTRE) / BOX_HALF
    axis = np.argmax(np.abs(rel), axis=-1)
    face = 2 * axis + (np.take_along_axis(rel, axis[..., None], -1)[..., 0] > 0)
    rgb = np.where(on[..., None], BOX_COLOURS[face], 0).astype(np.uint8)
    return rgb, np.where(on, t_near, 0).astype(np.float32)


def plane_mesh():
    vertices = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    uvs = np.stack([vertices[:, 0] + 0.5, 0.5 - vertices[:, 1]], axis=1)  # (0, 0) = top-left = (-0.5, +0.5)
    return vertices, faces, uvs


def box_mesh():
    """Unit-less box around the origin with an xatlas atlas (charts with gaps between them)."""
    xatlas = pytest.importorskip("xatlas")
    box = trimesh.creation.box(extents=[2 * BOX_HALF] * 3)
    vmapping, faces, uvs = xatlas.parametrize(box.vertices, box.faces)
    return box.vertices[vmapping].astype(np.float32), faces.astype(np.int32), uvs.astype(np.float32)


def texel_points(vertices, faces, uvs, T):
    """Surface point (object frame) of every texel centre inside a UV triangle; NaN elsewhere."""
    centres = (np.arange(T) + 0.5) / T
    u, v = np.meshgrid(centres, centres)
    points = np.full((T, T, 3), np.nan)
    for face in faces:  # a dozen triangles
        a, b, c = uvs[face]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        w0 = ((b[0] - u) * (c[1] - v) - (b[1] - v) * (c[0] - u)) / area
        w1 = ((c[0] - u) * (a[1] - v) - (c[1] - v) * (a[0] - u)) / area
        w2 = 1 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        p = w0[..., None] * vertices[face[0]] + w1[..., None] * vertices[face[1]] + w2[..., None] * vertices[face[2]]
        points[inside] = p[inside]
    return points


def pose_at(translation):
    pose = np.eye(4)
    pose[:3, 3] = translation
    return pose


def psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return 10 * np.log10(255**2 / mse)


def test_bake_plane_reproduces_the_colours():
    poses = cameras_above()
    rgb, depth = render_plane(poses)
    vertices, faces, uvs = plane_mesh()
    attrs = np.tile([0.0, 0.0, 0.0, 0.7, 0.2], (4, 1))
    T = 128
    (tex,) = fn.bake_textures([(vertices, faces, uvs)], [attrs], pose_at([0, 0, PLANE_HEIGHT])[None], T, rgb, depth,
                              K[None].repeat(len(poses), 0), poses, device="cpu")
    centres = (np.arange(T) + 0.5) / T
    x, y = np.meshgrid(centres - 0.5, 0.5 - centres)  # row = v, column = u
    expected = np.round(plane_colour(x, y) * 255).astype(np.uint8)
    inner = (np.abs(x) < 0.45) & (np.abs(y) < 0.45)
    assert np.all(tex.source[inner] == 2)
    assert psnr(tex.base_colour[inner], expected[inner]) > 30
    assert np.all(tex.source > 0)  # the two triangles cover every texel centre
    np.testing.assert_array_equal(tex.metallic_roughness[..., 0], 255)
    assert np.all(np.abs(tex.metallic_roughness[..., 1].astype(int) - 178) <= 1)
    assert np.all(np.abs(tex.metallic_roughness[..., 2].astype(int) - 51) <= 1)


def test_bake_box_unseen_face_takes_fallback_and_atlas_is_filled():
    poses = cameras_above(n=6, radius=1.2, height=1.0)
    rgb, depth = render_box(poses)
    vertices, faces, uvs = box_mesh()
    fallback = np.array([0.25, 0.5, 0.75])
    attrs = np.tile([*fallback, 0.5, 0.0], (len(vertices), 1))
    (tex,) = fn.bake_textures([(vertices, faces, uvs)], [attrs], pose_at(BOX_CENTRE)[None], 128, rgb, depth,
                              K[None].repeat(len(poses), 0), poses, device="cpu")
    colour, source = tex.base_colour.astype(int), tex.source
    # The bottom face (-z) is never seen: its texels, and only unseen ones, take the fallback colour.
    unseen = source == 1
    assert unseen.sum() > 0.1 * (source > 0).sum()
    assert np.all(np.abs(colour[unseen] - np.round(fallback * 255)) <= 1)
    # Texels away from the box's edges (bilinear sampling mixes faces within a pixel of an edge) carry
    # their face's colour when seen, the fallback when not.
    points = texel_points(vertices, faces, uvs, 128)
    rel = points / BOX_HALF  # the box is centred on its object frame's origin
    axis = np.argmax(np.abs(rel), axis=-1)
    face = 2 * axis + (np.take_along_axis(rel, axis[..., None], -1)[..., 0] > 0)
    interior = (np.sort(np.abs(rel), axis=-1)[..., 1] < 0.85) & (source > 0)
    expected = np.where((face == 4)[..., None], np.round(fallback * 255), BOX_COLOURS[face])
    assert np.all(source[interior & (face == 4)] == 1) and np.all(source[interior & (face != 4)] == 2)
    assert np.mean(np.abs(colour[interior] - expected[interior]).max(axis=-1) <= 3) > 0.99
    # Every texel is filled: padding between charts (never black), also after mip-mapping.
    assert np.any(source == 0)
    level = colour.astype(float)
    for _ in range(4):
        assert level.max(axis=-1).min() >= 60 - 1
        level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])


def test_room_shell_views_are_chosen_by_what_they_see():
    """Cameras inside a room shell: its box ranks no frame, so the views come from what each frame sees.
    A capture that looks at one wall for 20 frames and then turns to the opposite wall for 4 still gets
    that wall's texture from those 4, where the first 16 frames (all of the first wall) would not."""
    from raycast_room import RaycastRoom, intrinsics, room_boxes

    from backend.meshing.uv import box_charts

    boxes = room_boxes(objects=False)
    room = RaycastRoom(boxes)
    eye = np.array([0.0, 0.0, 1.4])
    poses = [look_at(eye, (2.0, 0.3 * np.sin(i), 1.0)) for i in range(20)]
    poses += [look_at(eye, (-2.0, 0.3 * np.sin(i), 1.0)) for i in range(4)]
    Kr = intrinsics(W, H)
    frames = [room.render(T, Kr, W, H) for T in poses]
    shell = trimesh.util.concatenate([trimesh.creation.box(bounds=np.array(b)) for b in boxes])
    vmap, faces, uvs, T = box_charts(shell.vertices, shell.faces, 256)
    vertices = shell.vertices[vmap].astype(np.float32)
    attrs = np.tile([0.5, 0.5, 0.5, 0.8, 0.0], (len(vertices), 1)).astype(np.float32)
    (tex,) = fn.bake_textures([(vertices, faces, uvs)], [attrs], np.eye(4)[None], T,
                              np.stack([f.rgb for f in frames]), np.stack([f.depth for f in frames]),
                              np.stack([Kr] * len(frames)), np.stack(poses), max_views=16, device="cpu")
    points = texel_points(vertices, faces, uvs, T)
    # the far wall's inner face (x = -2), away from its edges and the floor
    far = (np.abs(points[..., 0] + 2.0) < 1e-3) & (np.abs(points[..., 1]) < 1.0) & (np.abs(points[..., 2] - 1.0) < 0.4)
    assert far.sum() > 100
    assert np.mean(tex.source[far] == 2) > 0.95
    wall = room.box_colors[1]  # room_boxes: floor, then the x = -2 wall
    assert np.mean(np.abs(tex.base_colour[far].astype(int) - wall).max(axis=-1) <= 3) > 0.95


def test_bake_batched_equals_one_at_a_time():
    poses = cameras_above(n=5)
    rgb_a, depth_a = render_plane(poses)
    rgb_b, depth_b = render_box(poses)
    near = (depth_b > 0) & ((depth_a == 0) | (depth_b < depth_a))
    rgb = np.where(near[..., None], rgb_b, rgb_a)
    depth = np.where(near, depth_b, depth_a)
    meshes = [plane_mesh(), box_mesh()]
    attrs = [np.tile([0.1, 0.2, 0.3, 0.6, 0.0], (len(m[0]), 1)) for m in meshes]
    object_poses = np.stack([pose_at([0, 0, PLANE_HEIGHT - 0.3]), pose_at(BOX_CENTRE)])
    Ks = K[None].repeat(len(poses), 0)
    progress = fn.Progress()
    batched = fn.bake_textures(meshes, attrs, object_poses, [64, 96], rgb, depth, Ks, poses, device="cpu",
                               progress=progress)
    assert (progress.done, progress.total) == (2, 2)
    for b in range(2):
        (alone,) = fn.bake_textures([meshes[b]], [attrs[b]], object_poses[b : b + 1], [64, 96][b], rgb, depth, Ks,
                                    poses, device="cpu")
        for got, want in zip(batched[b], alone):
            assert got.tobytes() == want.tobytes()
    # a capture's frames as they are held (one image each, not stacked) bake the same atlases
    per_frame = fn.bake_textures(meshes, attrs, object_poses, [64, 96], [np.array(x) for x in rgb],
                                 [np.array(x) for x in depth], Ks, poses, device="cpu")
    for b in range(2):
        for got, want in zip(per_frame[b], batched[b]):
            assert got.tobytes() == want.tobytes()


def _dilate_reference(colour, mr, filled, rounds):
    """The padding contract by full sweeps: each round every empty texel with filled 8-neighbours takes
    their rounded integer mean; then what is still empty takes the mean of the filled texels."""
    colour, mr, filled = colour.astype(np.int64), mr.astype(np.int64), filled.copy()
    T = len(filled)
    for _ in range(rounds):
        pad_f = np.pad(filled, 1)
        pad_c, pad_m = np.pad(colour * filled[..., None], ((1, 1), (1, 1), (0, 0))), np.pad(
            mr * filled[..., None], ((1, 1), (1, 1), (0, 0)))
        n = sum(pad_f[1 + dy:1 + dy + T, 1 + dx:1 + dx + T].astype(np.int64)
                for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)
        sc = sum(pad_c[1 + dy:1 + dy + T, 1 + dx:1 + dx + T] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)
        sm = sum(pad_m[1 + dy:1 + dy + T, 1 + dx:1 + dx + T] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)
        grow = ~filled & (n > 0)
        if not grow.any():
            break
        safe = np.maximum(n, 1)[..., None]
        colour[grow] = ((sc + safe // 2) // safe)[grow]
        mr[grow] = ((sm + safe // 2) // safe)[grow]
        filled = filled | grow
    count = filled.sum()
    colour[~filled] = (colour[filled].sum(axis=0) + count // 2) // count
    mr[~filled] = (mr[filled].sum(axis=0) + count // 2) // count
    return colour.astype(np.uint8), mr.astype(np.uint8)


def test_bake_padding_matches_full_sweep_dilation():
    poses = cameras_above(n=6, radius=1.2, height=1.0)
    rgb, depth = render_box(poses)
    vertices, faces, uvs = box_mesh()
    attrs = np.tile([0.25, 0.5, 0.75, 0.5, 0.0], (len(vertices), 1))
    args = ([(vertices, faces, uvs)], [attrs], pose_at(BOX_CENTRE)[None], 128, rgb, depth,
            K[None].repeat(len(poses), 0), poses)
    (unpadded,) = fn.bake_textures(*args, padding_iterations=0, device="cpu")
    for rounds in (3, 16):
        (padded,) = fn.bake_textures(*args, padding_iterations=rounds, device="cpu")
        colour, mr = _dilate_reference(unpadded.base_colour, unpadded.metallic_roughness, unpadded.source > 0, rounds)
        np.testing.assert_array_equal(padded.base_colour, colour)
        np.testing.assert_array_equal(padded.metallic_roughness, mr)


# ---- CPU and CUDA agree -------------------------------------------------------------------------

@pytest.mark.gpu
def test_cuda_matches_cpu():
    if not fn.cuda_available():
        pytest.skip("no CUDA device, or fire3d_native built without CUDA")
    grids = [make() for make in SHAPES.values()]
    cpu = fn.mesh_sdf(grids, np.zeros((len(grids), 3)), 1.0, device="cpu")
    gpu = fn.mesh_sdf(grids, np.zeros((len(grids), 3)), 1.0, device="cuda")
    for a, b in zip(cpu, gpu):
        np.testing.assert_array_equal(a.faces, b.faces)
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-5)
    poses = cameras_above(n=6, radius=1.2, height=1.0)
    rgb, depth = render_box(poses)
    mesh = box_mesh()
    attrs = [np.tile([0.25, 0.5, 0.75, 0.5, 0.0], (len(mesh[0]), 1))]
    args = ([mesh], attrs, pose_at(BOX_CENTRE)[None], 128, rgb, depth, K[None].repeat(len(poses), 0), poses)
    (tex_cpu,) = fn.bake_textures(*args, device="cpu")
    (tex_gpu,) = fn.bake_textures(*args, device="cuda")
    np.testing.assert_array_equal(tex_cpu.source, tex_gpu.source)
    diff = np.abs(tex_cpu.base_colour.astype(int) - tex_gpu.base_colour.astype(int))
    assert diff.max() <= 1 and np.mean(diff > 0) < 1e-3
    np.testing.assert_array_equal(tex_cpu.metallic_roughness, tex_gpu.metallic_roughness)


def test_thread_count_does_not_change_results():
    grids = [blob_sdf(7, 20), random_occupancy_sdf(4, 12)]
    poses = cameras_above(n=4)
    rgb, depth = render_box(poses)
    mesh = box_mesh()
    attrs = [np.tile([0.25, 0.5, 0.75, 0.5, 0.0], (len(mesh[0]), 1))]
    results = []
    before = fn.get_num_threads()
    try:
        for threads in (1, 2):
            fn.set_num_threads(threads)
            meshes = fn.mesh_sdf(grids, np.zeros((2, 3)), 1.0, device="cpu")
            (tex,) = fn.bake_textures([mesh], attrs, pose_at(BOX_CENTRE)[None], 64, rgb, depth,
                                      K[None].repeat(len(poses), 0), poses, device="cpu")
            results.append([m.vertices.tobytes() + m.faces.tobytes() for m in meshes] + [a.tobytes() for a in tex])
    finally:
        fn.set_num_threads(before)
    assert results[0] == results[1]


# ---- carving: nearest points --------------------------------------------------------------------

def test_nearest_points_equal_scipy_ckdtree():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(5)
    # A clustered cloud (surfaces of a few boxes) and grid samples in and around it, as carving queries them.
    points = np.concatenate([rng.uniform(lo, np.add(lo, size), (4000, 3))
                             for lo, size in [((0, 0, 0), (1, 0.02, 1)), ((0.2, 0.3, 0), (0.5, 0.5, 0.01)),
                                              ((-0.5, -0.5, 0.3), (0.05, 1.5, 0.05))]])
    axes = [np.linspace(-0.8, 1.2, 37, dtype=np.float32)] * 3
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    queries = np.concatenate([grid, rng.uniform(-3, 3, (2000, 3)).astype(np.float32)])
    tree = cKDTree(points)
    for bound in (np.inf, 0.15, 0.01):
        want_d, want_i = tree.query(queries, k=1, distance_upper_bound=bound)
        got_d, got_i = fn.nearest_points(points, queries, bound)
        np.testing.assert_array_equal(got_d, want_d)
        np.testing.assert_array_equal(got_i, want_i)
    assert np.isinf(got_d).any() and np.isfinite(got_d).any()
    # One bound per query, mixed in any order (carving bounds each sample by its own grid's band).
    bounds = rng.choice([np.inf, 0.15, 0.01, 0.0], len(queries))
    got_d, got_i = fn.nearest_points(points, queries, bounds)
    for bound in (np.inf, 0.15, 0.01, 0.0):
        mine = bounds == bound
        want_d, want_i = tree.query(queries[mine], k=1, distance_upper_bound=bound)
        np.testing.assert_array_equal(got_d[mine], want_d)
        np.testing.assert_array_equal(got_i[mine], want_i)
    with pytest.raises(ValueError, match="one per query"):
        fn.nearest_points(points, queries, bounds[:-1])


def test_nearest_points_of_brick_ordered_samples_equal_one_query_at_a_time():
    """Carving passes its samples brick by brick; a brick's unbounded queries are answered from one
    shared candidate list, which must give each query's own answer, ties included."""
    from scipy.spatial import cKDTree

    from backend.reconstruction.geometric import _brick_order

    rng = np.random.default_rng(7)
    points = np.concatenate([rng.uniform(lo, np.add(lo, size), (3000, 3))
                             for lo, size in [((0, 0, 0), (1, 0.02, 1)), ((0.2, 0.3, 0), (0.5, 0.5, 0.01))]])
    points = np.concatenate([points, points[::7]])  # duplicates: ties between two indices
    dims = np.array([41, 38, 45])
    axes = [np.linspace(-0.3, 1.3, n, dtype=np.float32) for n in dims]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)[_brick_order(dims)]
    bounds = np.where(rng.uniform(size=len(grid)) < 0.8, np.inf, 0.02)
    got_d, got_i = fn.nearest_points(points, grid, bounds)
    shuffled = rng.permutation(len(grid))  # scattered: every query searched on its own
    alone_d, alone_i = fn.nearest_points(points, grid[shuffled], bounds[shuffled])
    np.testing.assert_array_equal(got_d[shuffled], alone_d)
    np.testing.assert_array_equal(got_i[shuffled], alone_i)
    unbounded = np.isinf(bounds)
    want_d, _ = cKDTree(points).query(grid[unbounded], k=1)
    np.testing.assert_array_equal(got_d[unbounded], want_d)


def test_nearest_points_ties_go_to_the_lowest_index_in_any_order_and_thread_count():
    rng = np.random.default_rng(6)
    base = rng.uniform(0, 1, (500, 3))
    points = np.concatenate([base, base, base[:100]])  # every point three or two times over
    queries = rng.uniform(-0.2, 1.2, (5000, 3)).astype(np.float32)
    order = rng.permutation(len(queries))
    before = fn.get_num_threads()
    try:
        results = []
        for threads in (1, 2):
            fn.set_num_threads(threads)
            d, i = fn.nearest_points(points, queries)
            d_perm, i_perm = fn.nearest_points(points, queries[order])
            np.testing.assert_array_equal(d_perm, d[order])
            np.testing.assert_array_equal(i_perm, i[order])
            results.append((d, i))
    finally:
        fn.set_num_threads(before)
    assert np.all(results[0][1] < 500)
    np.testing.assert_array_equal(results[0][1], results[1][1])
    empty_d, empty_i = fn.nearest_points(np.zeros((0, 3)), queries[:3])
    assert np.all(np.isinf(empty_d)) and np.all(empty_i == 0)
