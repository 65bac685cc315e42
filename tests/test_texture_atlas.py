"""Texture atlases sized to what the capture saw (MeshingConfig.texture_fit = "capture")."""

import numpy as np
import trimesh

from backend.capture.types import Capture, Frame
from backend.meshing.assets import finest_footprints
from backend.meshing.uv import box_charts


def looking_down_from(height: float, width: int = 320, focal: float = 260.0) -> Frame:
    """A camera ``height`` metres above the origin, looking straight down."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z (forward) = world -z
    T[2, 3] = height
    K = np.array([[focal, 0, width / 2], [0, focal, width * 3 / 8], [0, 0, 1]])
    return Frame(rgb=np.zeros((width * 3 // 4, width, 3), np.uint8), depth=None, K=K, T_world_cam=T)


def test_the_footprint_is_what_the_nearest_camera_gives_a_pixel():
    plate = trimesh.creation.box([0.4, 0.4, 0.01])
    far, near = looking_down_from(3.0), looking_down_from(1.0)
    (only_far,) = finest_footprints(Capture(frames=[far]), [(plate.vertices, plate.faces, np.eye(4))])
    (both,) = finest_footprints(Capture(frames=[far, near]), [(plate.vertices, plate.faces, np.eye(4))])
    assert abs(only_far - 3.0 / 260) < 0.0005 and abs(both - 1.0 / 260) < 0.0005
    unseen = np.eye(4)
    unseen[:3, 3] = [30.0, 0.0, 0.0]
    assert finest_footprints(Capture(frames=[near]), [(plate.vertices, plate.faces, unseen)])[0] == np.inf


def texel_m(uvs: np.ndarray, vertices: np.ndarray, faces: np.ndarray, atlas: int) -> float:
    """Median surface length of one texel."""
    edge_uv = np.linalg.norm(uvs[faces[:, 1]] - uvs[faces[:, 0]], axis=1) * atlas
    edge_m = np.linalg.norm(vertices[faces[:, 1]] - vertices[faces[:, 0]], axis=1)
    return float(np.median(edge_m[edge_uv > 0] / edge_uv[edge_uv > 0]))


def test_an_atlas_is_the_smallest_that_keeps_texels_within_the_footprint():
    box = trimesh.creation.box([0.3, 0.2, 0.25]).subdivide()
    sizes = {}
    for footprint in (0.002, 0.004, 0.008, 0.05):
        vmap, faces, uvs, size = box_charts(box.vertices, box.faces, 2048, texel_m=footprint)
        texel = texel_m(uvs, box.vertices[vmap], faces, size)
        # the footprint's texel size, not finer: the atlas's spare room holds nothing to bake
        assert footprint * 0.99 <= texel <= footprint * 1.01 or (size == 128 and texel <= footprint)
        if size > 128:  # the next smaller atlas would have been too coarse
            vmap2, faces2, uvs2, half = box_charts(box.vertices, box.faces, size // 2)
            assert texel_m(uvs2, box.vertices[vmap2], faces2, half) > footprint
        sizes[footprint] = size
    assert sizes[0.002] > sizes[0.004] > sizes[0.008] >= sizes[0.05] == 128
    # without a footprint, or when the largest allowed is too coarse, the atlas is the given size
    assert box_charts(box.vertices, box.faces, 512)[3] == 512
    assert box_charts(box.vertices, box.faces, 512, texel_m=0.0001)[3] == 512


def test_charts_too_many_for_a_small_atlas_get_a_larger_one():
    # 300 separate little cubes: 1800 charts, whose padding alone would not fit in 128 x 128
    cubes = trimesh.util.concatenate([trimesh.creation.box([0.01] * 3).apply_translation(
        [0.03 * (i % 20), 0.03 * (i // 20), 0]) for i in range(300)])
    _, _, uvs, size = box_charts(cubes.vertices, cubes.faces, 1024, texel_m=0.05)
    assert size > 128 and uvs.min() >= 0 and uvs.max() <= 1


def test_a_room_shell_spends_its_atlas_on_the_inside_at_the_captured_density():
    from raycast_room import room_boxes

    from backend.meshing.assets import faces_no_camera_sees

    # floor slab and four 10 cm walls, as closed boxes; cameras stand inside
    shell = trimesh.util.concatenate([trimesh.creation.box(bounds=np.array(b)) for b in room_boxes(objects=False)])
    cameras = np.array([[0.5, 0.3, 1.4], [-0.8, -0.5, 1.5]])
    hidden = faces_no_camera_sees(shell.vertices, shell.faces, np.eye(4), cameras)
    centroid = shell.triangles_center
    inside = np.all(np.abs(centroid[:, :2]) <= [2.0 + 1e-6, 2.5 + 1e-6], axis=1) & (centroid[:, 2] >= -1e-6)
    facing_in = np.einsum("ij,ij->i", shell.face_normals, [0.0, 0.0, 1.4] - centroid) > 0
    np.testing.assert_array_equal(~hidden, inside & facing_in)

    footprint = 0.01
    vmap, faces, uvs, size = box_charts(shell.vertices, shell.faces, 4096, texel_m=footprint, hidden=hidden)
    seen = ~hidden
    # the inside at the capture's density, the outside next to none
    assert abs(texel_m(uvs, shell.vertices[vmap], faces[seen], size) / footprint - 1) < 0.02
    texels = uv_texels(uvs, faces, size)
    assert texels[hidden].sum() < 0.01 * texels[seen].sum()
    # not knowing what is hidden, the outside would double the texels to bake
    _, faces_all, uvs_all, size_all = box_charts(shell.vertices, shell.faces, 4096, texel_m=footprint)
    assert uv_texels(uvs_all, faces_all, size_all).sum() > 1.8 * texels.sum()


def uv_texels(uvs: np.ndarray, faces: np.ndarray, atlas: int) -> np.ndarray:
    """Texels each face covers."""
    a, b, c = (uvs[faces[:, k]] * atlas for k in range(3))
    return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
