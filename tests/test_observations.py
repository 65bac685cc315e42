"""Fused clouds, voxel downsampling, visibility and TSDF against a raycast box room."""

import dataclasses

import numpy as np
import pytest
from raycast_room import circle_poses, intrinsics, room_capture

from backend.capture.observations import (
    DepthMargin,
    Visibility,
    backproject,
    classify_visibility,
    count_visibility,
    fuse_point_cloud,
    tsdf_mesh,
    voxel_downsample,
)
from backend.capture.types import Capture, Frame
from backend.reconstruction.geometric import _brick_order


@pytest.fixture(scope="module")
def room():
    return room_capture(circle_poses(8), width=160, height=120)


def test_fused_cloud_lies_on_the_room_with_normals_facing_its_cameras(room):
    capture, scene = room
    cloud = fuse_point_cloud(capture, voxel_size=0.01)
    assert len(cloud) > 10_000
    distance = scene.distance(cloud.points)
    # Voxel means straddling a box edge sit slightly inside the corner; everything else is exact.
    assert np.percentile(distance, 99) < 0.005
    assert distance.max() < 0.01

    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-4)
    centres = np.stack([f.T_world_cam[:3, 3] for f in capture.frames])
    to_camera = centres[cloud.frame] - cloud.points
    assert np.all(np.einsum("ij,ij->i", cloud.normals, to_camera) > 0)
    # Open floor (away from boxes and walls) has normals +Z.
    open_floor = (np.abs(cloud.points[:, 2]) < 0.003) & (np.abs(cloud.points[:, 0]) < 1.5) & (
        cloud.points[:, 1] < -1.0)
    assert open_floor.sum() > 500
    assert np.median(cloud.normals[open_floor, 2]) > np.cos(np.radians(2))

    assert cloud.colors.min() >= 0 and cloud.colors.max() <= 1
    assert cloud.view_count.min() >= 1 and cloud.view_count.max() <= len(capture.frames)
    assert cloud.view_count[open_floor].max() >= 3  # overlapping views merged into one point


def test_each_fused_point_back_projects_from_its_frame_and_pixel(room):
    capture, _ = room
    cloud = fuse_point_cloud(capture, voxel_size=0.02, stride=2)
    for i in np.unique(cloud.frame):
        mine = cloud.frame == i
        frame = capture.frames[i]
        u, v = cloud.pixel[mine].T
        z = frame.depth[v, u]
        assert np.all(z > 0)
        cam = np.stack([(u - frame.K[0, 2]) / frame.K[0, 0] * z, (v - frame.K[1, 2]) / frame.K[1, 1] * z, z], 1)
        world = cam @ frame.T_world_cam[:3, :3].T + frame.T_world_cam[:3, 3]
        assert np.all(np.linalg.norm(world - cloud.points[mine], axis=1) < 0.02 * np.sqrt(3))
        assert np.all(np.abs(cloud.colors[mine] - frame.rgb[v, u] / 255.0) < 1.0)


def test_voxel_downsample_averages_points_and_attributes_per_voxel():
    points = np.array([[0.01, 0.01, 0.01], [0.05, 0.03, 0.01], [0.15, 0.0, 0.0], [0.19, 0.09, 0.09]])
    labels = np.array([1.0, 3.0, 10.0, 20.0])
    groups = voxel_downsample(points, 0.1, labels)
    assert len(groups.points) == 2
    np.testing.assert_array_equal(groups.counts, [2, 2])
    first, second = groups.inverse[0], groups.inverse[2]
    assert groups.inverse[1] == first and groups.inverse[3] == second and first != second
    np.testing.assert_allclose(groups.points[first], [0.03, 0.02, 0.01])
    np.testing.assert_allclose(groups.points[second], [0.17, 0.045, 0.045])
    np.testing.assert_allclose(groups.attributes[0][[first, second]], [2.0, 15.0])


def _wall_frame(depth_value: float, width: int = 64, height: int = 48) -> Frame:
    depth = np.full((height, width), depth_value, np.float32)
    depth[:, : width // 4] = 0  # left quarter invalid
    return Frame(rgb=np.zeros((height, width, 3), np.uint8), depth=depth, K=intrinsics(width, height),
                 T_world_cam=np.eye(4), name="wall")


def test_visibility_of_points_around_a_wall():
    frame = _wall_frame(2.0)
    points = np.array([
        [0.0, 0.0, 1.0],    # in front of the wall: seen through
        [0.0, 0.0, 2.01],   # on it
        [0.1, 0.1, 3.0],    # behind it
        [10.0, 0.0, 2.0],   # outside the image
        [0.0, 0.0, -1.0],   # behind the camera
        [-1.0, 0.0, 2.0],   # projects onto invalid depth
    ])
    expected = [Visibility.FREE, Visibility.SURFACE, Visibility.OCCLUDED, Visibility.UNOBSERVED,
                Visibility.UNOBSERVED, Visibility.UNOBSERVED]
    np.testing.assert_array_equal(classify_visibility(frame, points), expected)
    np.testing.assert_array_equal(classify_visibility(frame, points.astype(np.float32)), expected)
    # A wider margin swallows the free point: margin grows with depth squared.
    wide = DepthMargin(base=0.0, per_m2=0.3)
    assert classify_visibility(frame, points[:1], wide)[0] == Visibility.SURFACE

    # A second frame whose surface is right in front of the camera hides everything.
    blocked = Frame(rgb=frame.rgb, depth=np.full_like(frame.depth, 0.5), K=frame.K, T_world_cam=np.eye(4))
    counts = count_visibility(Capture(frames=[frame, blocked]), points)
    np.testing.assert_array_equal(counts.free, [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(counts.surface, [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(counts.occluded, [1, 1, 2, 0, 0, 1])
    np.testing.assert_array_equal(counts.observed, [2, 2, 2, 0, 0, 1])


def test_native_visibility_counts_equal_the_per_frame_classes(room):
    """float32 points are counted in the native module: the same classes as the NumPy per-frame test."""
    capture, _ = room
    rng = np.random.default_rng(1)
    # The whole room and beyond it (behind cameras, outside images), and points on observed surfaces
    # where the margin decides between classes.
    points = [rng.uniform([-3.0, -3.5, -0.5], [3.0, 3.5, 3.0], (30_000, 3))]
    for frame in capture.frames[:3]:
        surface, _, _ = backproject(frame, stride=4)
        points.append(surface + rng.normal(0.0, 0.02, surface.shape))
    # Grid samples brick by brick, as carving passes them: runs of neighbours the native count may
    # take whole (all free or all hidden), also across a hole in one frame's depth.
    axes = [np.arange(-2.9, 2.9, 0.08), np.arange(-3.4, 3.4, 0.08), np.arange(-0.2, 2.7, 0.08)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    points.append(grid[_brick_order(np.array([len(a) for a in axes]))])
    points = np.concatenate(points).astype(np.float32)
    holed = capture.frames[1].depth.copy()
    holed[30:70, 40:100] = 0.0
    capture = Capture(frames=[capture.frames[0], dataclasses.replace(capture.frames[1], depth=holed),
                              *capture.frames[2:]])
    for margin, frames in [(DepthMargin(), None), (DepthMargin(base=0.01, per_m=0.003, per_m2=0.004), [0, 1, 2, 5])]:
        counts = count_visibility(capture, points, margin, frames=frames)
        want = np.zeros((3, len(points)), np.int32)
        for i in range(len(capture.frames)) if frames is None else frames:
            code = classify_visibility(capture.frames[i], points, margin)
            for k, cls in enumerate((Visibility.FREE, Visibility.SURFACE, Visibility.OCCLUDED)):
                want[k] += code == cls
        assert want[1].sum() > 1000  # the surface points exercise the margin
        np.testing.assert_array_equal(counts.free, want[0])
        np.testing.assert_array_equal(counts.surface, want[1])
        np.testing.assert_array_equal(counts.occluded, want[2])


def test_native_visibility_counts_only_frames_the_normals_face(room):
    capture, _ = room
    rng = np.random.default_rng(2)
    frame = capture.frames[1]
    surface, _, _ = backproject(frame, stride=3)
    points = (surface + rng.normal(0.0, 0.01, surface.shape)).astype(np.float32)
    normals = rng.normal(size=points.shape).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    margin = DepthMargin(base=0.02, per_m=0.01, per_m2=0.0)
    counts = count_visibility(capture, points, margin, normals=normals, min_facing_cos=0.2)
    want = np.zeros(len(points), np.int32)
    for f in capture.frames:
        to_camera = f.T_world_cam[:3, 3] - points
        cos = np.einsum("ij,ij->i", to_camera, normals) / np.maximum(np.linalg.norm(to_camera, axis=1), 1e-9)
        want += (cos > 0.2) & (classify_visibility(f, points, margin) == Visibility.SURFACE)
    assert 0 < want.sum() < counts.surface.size * len(capture.frames)
    np.testing.assert_array_equal(counts.surface, want)
    with pytest.raises(ValueError, match="float32"):
        count_visibility(capture, points.astype(np.float64), margin, normals=normals)


def test_visibility_counts_carve_the_room(room):
    capture, scene = room
    rng = np.random.default_rng(0)
    points = rng.uniform([-1.9, -2.4, 0.05], [1.9, 2.4, 2.4], (20_000, 3)).astype(np.float32)
    counts = count_visibility(capture, points)
    inside_box = np.zeros(len(points), bool)
    for lo, hi in scene.boxes[5:]:  # the objects on the floor
        inside_box |= np.all((points > np.add(lo, 0.05)) & (points < np.subtract(hi, 0.05)), axis=1)
    assert inside_box.sum() > 50
    assert np.all(counts.free[inside_box] == 0)  # no camera looks through a solid box
    assert np.mean(counts.free[~inside_box] > 0) > 0.2  # a fair share of the air was seen through

    # Halfway along a camera's rays to the surfaces it saw is free; just beyond them is hidden.
    frame = capture.frames[0]
    surface, _, _ = backproject(frame, stride=8)
    eye = frame.T_world_cam[:3, 3]
    halfway = count_visibility(capture, eye + 0.5 * (surface - eye), frames=[0])
    assert np.all(halfway.free == 1)
    on = count_visibility(capture, surface, frames=[0])
    assert np.mean(on.surface == 1) > 0.99  # nearest-pixel rounding at depth edges aside
    ray = (surface - eye) / np.linalg.norm(surface - eye, axis=1, keepdims=True)
    beyond = count_visibility(capture, surface + 0.2 * ray, frames=[0])
    assert np.mean(beyond.occluded == 1) > 0.99


def test_tsdf_mesh_of_the_room_lies_on_its_surfaces(room):
    capture, scene = room
    mesh = tsdf_mesh(capture, voxel_length=0.04)
    assert len(mesh.faces) > 5_000
    distance = scene.distance(mesh.vertices)
    assert np.median(distance) < 0.005
    assert np.percentile(distance, 95) < 0.02
    # It covers what the cameras saw: fused points are near the mesh.
    import open3d as o3d

    mesh_scene = o3d.t.geometry.RaycastingScene()
    mesh_scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                             o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    seen = fuse_point_cloud(capture, voxel_size=0.05, stride=4).points
    coverage = mesh_scene.compute_distance(o3d.core.Tensor(seen.astype(np.float32))).numpy()
    assert np.mean(coverage < 0.03) > 0.95
    assert mesh.colors.shape == mesh.vertices.shape and mesh.colors.max() <= 1.0
    assert mesh.faces.max() < len(mesh.vertices)
    # Faces wind counter-clockwise seen from the free side: open-floor normals point up.
    corners = mesh.vertices[mesh.faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    centres = corners.mean(axis=1)
    open_floor = (np.abs(centres[:, 2]) < 0.03) & (np.abs(centres[:, 0]) < 1.0) & (centres[:, 1] < -1.0)
    assert open_floor.sum() > 100 and np.mean(normals[open_floor, 2] > 0) > 0.95
