"""Real captures read without hand edits, and their poses are right: frames agree with each other and
with the ground-truth mesh. This is what catches axis-convention and inverse-pose mistakes."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from backend.capture import CaptureConfig, read_capture, readers
from backend.capture.observations import backproject

pytestmark = pytest.mark.realdata


def read(path, **options):
    return read_capture(path, CaptureConfig(**{"level": False, "max_frames": 0, **options}))


def median_nn_distance(frame_a, frame_b, stride: int = 4) -> float:
    """Median distance from frame b's points (every ``stride``-th pixel) to frame a's nearest points (every
    pixel, so the sampling gap does not count as misalignment), over b's points inside a's view."""
    points_a = backproject(frame_a)[0]
    points_b = backproject(frame_b, stride)[0]
    # Keep b's points inside a's view frustum, so the overlap is compared, not the parts only b sees.
    T_cam_world = np.linalg.inv(frame_a.T_world_cam)
    cam = points_b @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = frame_a.K[0, 0] * cam[:, 0] / z + frame_a.K[0, 2]
        v = frame_a.K[1, 1] * cam[:, 1] / z + frame_a.K[1, 2]
    seen = (z > 0) & (u >= 0) & (u < frame_a.width) & (v >= 0) & (v < frame_a.height)
    assert seen.mean() > 0.3, "the two frames barely overlap; pick closer frames"
    distances, _ = cKDTree(points_a).query(points_b[seen])
    return float(np.median(distances))


@pytest.fixture(scope="module")
def data(shared_data):
    return shared_data


def test_icl_living_room_open3d_log(data):
    assert len(readers.parse(data / "icl_livingroom1", CaptureConfig()).frames) == 211
    capture = read(data / "icl_livingroom1", stride=10)  # frames 0, 10, ..., 100, ..., 130, ...
    assert capture.source_format == "open3d_log"
    frame = capture.frames[0]
    assert (frame.width, frame.height) == (640, 480)
    np.testing.assert_allclose(frame.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    valid = frame.depth[frame.depth > 0]
    assert 0.5 < np.median(valid) < 3.5  # millimetres read as metres
    for a, b in ((0, 10), (100, 130)):
        assert median_nn_distance(capture.frames[a // 10], capture.frames[b // 10]) < 0.02


def test_replica_office0(data):
    scene = data / "replica_office0_3dmatch" / "replica" / "office0"
    capture = read(scene)
    assert capture.source_format == "replica"
    assert len(capture.frames) == 4  # traj.txt has 2000 poses; the frames are the images present
    np.testing.assert_allclose(capture.frames[0].K, [[600, 0, 599.5], [0, 600, 339.5], [0, 0, 1]])
    assert median_nn_distance(capture.frames[0], capture.frames[3]) < 0.02


@pytest.mark.slow  # importing open3d alone can take > 10 s on a busy 2-core machine
def test_replica_frame_lies_on_its_gt_mesh(data):
    import open3d as o3d

    root = data / "replica_office0_3dmatch" / "replica"
    frame = read(root / "office0", max_frames=1).frames[0]
    mesh = o3d.t.io.read_triangle_mesh(str(root / "office0_mesh.ply"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    points = backproject(frame, stride=4)[0].astype(np.float32)
    distances = scene.compute_distance(o3d.core.Tensor(points)).numpy()
    assert np.median(distances) < 0.01


def test_3dmatch_per_frame_poses(data):
    capture = read(data / "replica_office0_3dmatch" / "3dmatch")
    assert capture.source_format == "seven_scenes"
    assert len(capture.frames) == 5
    np.testing.assert_allclose(capture.frames[0].K[0, 0], 570.342205)  # camera-intrinsics.txt, not the default
    assert median_nn_distance(capture.frames[0], capture.frames[1]) < 0.02
    # Frames 0 and 1 are too close for a wrong convention to show (an inverted pose still gives ~2 cm);
    # frames 116 and 422 are far apart: right poses agree within a few cm of Kinect noise, an inverted
    # pose or OpenGL axes miss by > 50 cm.
    assert median_nn_distance(capture.frames[3], capture.frames[4]) < 0.05
