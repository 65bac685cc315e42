"""Levelling turns a capture in an arbitrary world frame back to +Z up with the floor at z = 0."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from raycast_room import RaycastRoom, intrinsics, room_capture
from scipy.spatial.transform import Rotation

from backend.capture.leveling import _fit_plane, estimate_floor, level_capture, ransac_plane, rotation_between
from backend.capture.types import Capture
from backend.geometry import look_at

REPO = Path(__file__).resolve().parent.parent


def _disturbed(capture: Capture, seed: int) -> tuple[Capture, np.ndarray]:
    """The capture expressed in a randomly rotated and shifted world with unknown up."""
    rng = np.random.default_rng(seed)
    G = np.eye(4)
    G[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    G[:3, 3] = rng.uniform(-3, 3, 3)
    for frame in capture.frames:
        frame.T_world_cam = G @ frame.T_world_cam
    capture.up = None
    return capture, G


def _tilt_deg(levelled: Capture, G: np.ndarray) -> float:
    """Angle between the true up (the room's +Z carried through both maps) and +Z after levelling."""
    true_up = levelled.leveling_rotation @ G[:3, :3] @ np.array([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(true_up[2], -1, 1))))


def _to_level(levelled: Capture, G: np.ndarray, room_points: np.ndarray) -> np.ndarray:
    source = room_points @ G[:3, :3].T + G[:3, 3]
    return source @ levelled.leveling_rotation.T + levelled.leveling_translation


def _walk_poses(n: int, seed: int):
    """A person walking a circle at 1.2–1.7 m, looking inward and down at varying points."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 0.3, n)
    poses = []
    for a in angles:
        eye = (1.4 * np.cos(a), 1.6 * np.sin(a), rng.uniform(1.2, 1.7))
        target = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.8))
        poses.append(look_at(eye, target))
    return poses


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_levelling_a_randomly_rotated_room_brings_back_z_up_and_the_floor_to_zero(seed):
    capture, _ = room_capture(_walk_poses(10, seed), width=128, height=96, ceiling=seed == 2)
    capture, G = _disturbed(capture, seed)
    levelled = level_capture(capture)

    assert _tilt_deg(levelled, G) < 2.0
    np.testing.assert_array_equal(levelled.up, [0, 0, 1])
    floor = np.array([[x, y, 0.0] for x in (-1.5, 0, 1.5) for y in (-2.0, 0, 2.0)])
    assert np.all(np.abs(_to_level(levelled, G, floor)[:, 2]) < 0.02)
    # Poses moved with the world: camera heights above the floor are as rendered.
    original, _ = room_capture(_walk_poses(10, seed), width=8, height=6)
    heights = np.array([f.T_world_cam[2, 3] for f in levelled.frames])
    np.testing.assert_allclose(heights, [f.T_world_cam[2, 3] for f in original.frames], atol=0.02)
    # Yaw untouched: a rotation about Z only separates the true and the levelled frames.
    residual = levelled.leveling_rotation @ G[:3, :3]
    assert np.degrees(np.arccos(np.clip(residual[2, 2], -1, 1))) < 2.0


def test_floor_below_a_large_table_top_is_chosen():
    # The table top fills most views; the floor shows only as a rim around it.
    boxes = [((-2.0, -2.5, -0.1), (2.0, 2.5, 0.0)), ((-1.4, -1.8, 0.7), (1.4, 1.8, 0.75))]
    scene = RaycastRoom(boxes)
    K = intrinsics(128, 96)
    poses = [look_at((2.3 * np.cos(a), 2.3 * np.sin(a), 1.5), (0, 0, 0.3))
             for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    capture = Capture(frames=[scene.render(T, K, 128, 96) for T in poses])
    capture, G = _disturbed(capture, 5)
    floor = estimate_floor(capture)
    assert floor.from_floor_plane
    assert abs(floor.height - (G[:3, :3] @ [0, 0, 1]) @ G[:3, 3]) < 0.02  # the floor, not the table top
    levelled = level_capture(capture)
    assert _tilt_deg(levelled, G) < 2.0
    assert abs(_to_level(levelled, G, np.array([[1.8, 2.2, 0.0]]))[0, 2]) < 0.02


def _table_seen_from_above() -> tuple[Capture, np.ndarray]:
    """Photos aimed down at a table (as the kitchen photo set): the floor is out of sight, but chair seats and a
    cupboard stand lower than the table top, which no floor allows. In a disturbed world frame."""
    boxes = [((-0.8, -0.5, 0.70), (0.8, 0.5, 0.75)),  # the table top
             ((-1.3, -0.25, 0.40), (-0.9, 0.25, 0.45)), ((0.9, -0.25, 0.40), (1.3, 0.25, 0.45)),  # chair seats
             ((-1.0, 1.4, 0.0), (1.0, 1.8, 0.6))]  # a low cupboard behind the table
    scene = RaycastRoom(boxes)
    K = intrinsics(128, 96)
    poses = [look_at((1.3 * np.cos(a), 1.1 * np.sin(a), 1.3), (0, 0, 0.7))
             for a in np.linspace(0, 2 * np.pi, 10, endpoint=False)]
    capture = Capture(frames=[scene.render(T, K, 128, 96) for T in poses])
    return _disturbed(capture, 4)


def test_a_table_top_seen_from_above_without_the_floor_is_not_taken_for_the_floor():
    capture, G = _table_seen_from_above()
    floor = estimate_floor(capture)
    assert not floor.from_floor_plane and floor.surface == "table_top"
    levelled = level_capture(capture)
    assert _tilt_deg(levelled, G) < 2.0
    # The table top stands one table height (0.74 m) above the assumed floor, not at z = 0.
    top = _to_level(levelled, G, np.array([[0.0, 0.0, 0.75], [0.7, 0.4, 0.75]]))[:, 2]
    np.testing.assert_allclose(top, 0.74, atol=0.02)


def test_a_sprinkle_of_stereo_noise_below_the_floor_does_not_make_it_a_table_top():
    # Flying stereo pixels (2 % of each frame's depth, pushed far along their rays) and one frame whose whole
    # depth came out 60 % too deep put more than 1 % of the cloud below the floor, each point seen from one frame:
    # the floor is still the floor, at its height, and the cameras stand 1.2-1.7 m above it.
    capture, _ = room_capture(_walk_poses(12, 7), width=128, height=96)
    rng = np.random.default_rng(7)
    for frame in capture.frames:
        flying = rng.random(frame.depth.shape) < 0.02
        frame.depth = np.where(flying, frame.depth * rng.uniform(1.5, 3.0, frame.depth.shape), frame.depth)
    capture.frames[3].depth = capture.frames[3].depth * 1.6
    capture, G = _disturbed(capture, 7)
    floor = estimate_floor(capture)
    assert floor.from_floor_plane and floor.surface == "floor"
    assert abs(floor.height - (G[:3, :3] @ [0, 0, 1]) @ G[:3, 3]) < 0.03
    levelled = level_capture(capture, floor=floor)
    assert _tilt_deg(levelled, G) < 2.0
    heights = [f.T_world_cam[2, 3] for f in levelled.frames]
    assert 1.17 < min(heights) and max(heights) < 1.73


def test_the_floor_found_does_not_depend_on_the_thread_count():
    # Open3D's plane RANSAC gave another plane with 4 threads than with 2 on this scene; ours is seeded NumPy.
    script = ("import sys; sys.path.insert(0, 'tests'); import test_leveling as t; "
              "from backend.capture.leveling import estimate_floor; "
              "f = estimate_floor(t._table_seen_from_above()[0]); print(repr((f.up.tolist(), f.height, f.surface)))")
    found = set()
    for threads in ("1", "4"):
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        run = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env, capture_output=True, text=True,
                             check=True)
        found.add(run.stdout.strip().splitlines()[-1])
    assert len(found) == 1, found


def test_a_noisy_floor_comes_out_level_whatever_ransac_drew():
    # Stereo's floor: 5 x 5 m, depth noise of 4 cm against the 3 cm inlier distance, and a wall beside it. A
    # single refit kept the best draw's tilt (up to 0.35 degrees over these draws); with the RGB-only scale
    # taken from a table top's height above this floor, that tilt moved the room video's scale by 3 %.
    rng = np.random.default_rng(5)
    n = 20000
    floor = np.column_stack([rng.uniform(-2.5, 2.5, n), rng.uniform(-2.5, 2.5, n), rng.normal(0, 0.04, n)])
    wall = np.column_stack([rng.uniform(-2.5, 2.5, n // 2), 2.5 + rng.normal(0, 0.02, n // 2),
                            rng.uniform(0, 2.5, n // 2)])
    points = np.concatenate([floor, wall])
    for seed in range(10):
        normal, _ = _fit_plane(points[ransac_plane(points, 0.03, np.random.default_rng(seed))])
        assert np.degrees(np.arccos(abs(normal[2]))) < 0.2


def test_without_a_floor_the_mean_camera_up_is_used():
    # Cameras held upright facing one wall: the only plane is vertical, so no floor qualifies.
    scene = RaycastRoom([((-3.0, 2.0, 0.3), (3.0, 2.1, 2.7))])
    K = intrinsics(96, 72)
    poses = [look_at((x, 0.5, h), (x + dx, 2.0, h)) for x, h, dx in
             [(-0.8, 1.3, 0.2), (-0.3, 1.6, -0.1), (0.2, 1.4, 0.3), (0.7, 1.5, -0.2)]]
    capture = Capture(frames=[scene.render(T, K, 96, 72) for T in poses])
    capture, G = _disturbed(capture, 9)
    assert not estimate_floor(capture).from_floor_plane
    levelled = level_capture(capture)
    assert _tilt_deg(levelled, G) < 2.0


def test_rotation_between_handles_opposite_and_equal_vectors():
    z = np.array([0.0, 0.0, 1.0])
    for a in (z, -z, np.array([0.3, -0.5, 0.8])):
        R = rotation_between(a, z)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), z, atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize("tier", ["cluttered", "noisy"])
def test_levelling_a_rotated_benchmark_scene(tier, tmp_path):
    from backend.capture import readers, source
    from backend.capture.types import CaptureConfig
    from backend.eval.synth import generate_scene

    folder = generate_scene(tier, 4, tmp_path / "scene", width=128, height=96, n_frames=16)
    capture = source.load(readers.parse(folder, CaptureConfig()), CaptureConfig())
    floor_xy = np.array([f.T_world_cam[:2, 3] for f in capture.frames])
    capture, G = _disturbed(capture, 11)
    levelled = level_capture(capture)
    assert _tilt_deg(levelled, G) < 2.0
    # The floor under the camera path is at z = 0 (the benchmark's floor is its z = 0 plane).
    under_cameras = np.c_[floor_xy, np.zeros(len(floor_xy))]
    assert np.all(np.abs(_to_level(levelled, G, under_cameras)[:, 2]) < 0.02)
