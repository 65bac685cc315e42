"""Synthetic benchmark captures: the ground truth agrees with what the cameras saw."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from backend.capture import read_capture, readers, source
from backend.capture.ground_truth import load_ground_truth
from backend.capture.observations import backproject
from backend.capture.types import CaptureConfig
from backend.errors import Fire3DError
from backend.eval.synth import generate_scene
from backend.eval.synth.noise import depth_sigma, quantisation_step
from backend.eval.synth.render_raycast import RaycastRenderer
from backend.eval.synth.scene import build_scene


def _read(path: Path):
    options = CaptureConfig()
    return source.load(readers.parse(path, options), options)


@pytest.fixture(scope="module")
def sparse(tmp_path_factory) -> Path:
    return generate_scene("sparse", 3, tmp_path_factory.mktemp("synth") / "sparse", width=160, height=120, n_frames=12)


@pytest.fixture(scope="module")
def cluttered(tmp_path_factory) -> Path:
    return generate_scene("cluttered", 5, tmp_path_factory.mktemp("synth") / "cluttered", width=80, height=60,
                          n_frames=8)


@pytest.fixture(scope="module")
def noisy(tmp_path_factory) -> Path:
    return generate_scene("noisy", 2, tmp_path_factory.mktemp("synth") / "noisy", width=160, height=120, n_frames=8)


@pytest.fixture(params=["sparse", "cluttered"])
def exact_capture(request) -> Path:
    return request.getfixturevalue(request.param)


def test_capture_reads_back_with_the_capture_reader(sparse):
    capture = _read(sparse)
    meta = json.loads((sparse / "capture.json").read_text())
    assert meta["format"] == "fire3d-capture" and meta["up"] == [0, 0, 1]
    assert len(capture.frames) == 12 and capture.has_depth and capture.has_poses
    gt = load_ground_truth(sparse)
    assert capture.gt_dir is not None and Path(capture.gt_dir).resolve() == gt.gt_dir.resolve()
    for frame, entry, T_exact in zip(capture.frames, meta["frames"], gt.camera_poses()):
        assert frame.rgb.shape == (120, 160, 3)
        np.testing.assert_array_equal(frame.K, entry["K"])
        np.testing.assert_array_equal(frame.T_world_cam, entry["T_world_cam"])
        np.testing.assert_allclose(frame.T_world_cam, T_exact, atol=1e-12)  # exact tiers write exact poses
        assert np.mean(frame.depth > 0) > 0.9  # a closed room: nearly every pixel hits something
    assert gt.instances(0).dtype == np.uint16 and gt.instances(0).shape == (120, 160)


def test_every_mask_pixel_back_projects_onto_its_gt_mesh(exact_capture):
    capture, gt = _read(exact_capture), load_ground_truth(exact_capture)
    meshes = {o.instance_value: o.load_mesh() for o in gt.objects}
    meshes[gt.meta["background"]["instance_value"]] = gt.background_mesh()
    rng = np.random.default_rng(0)
    seen = set()
    for i, frame in enumerate(capture.frames):
        points, _, pixels = backproject(frame)
        values = gt.instances(i)[pixels[:, 1], pixels[:, 0]]
        assert np.all(values > 0)
        for value in np.unique(values):
            pts = points[values == value]
            pts = pts[rng.choice(len(pts), min(len(pts), 300), replace=False)]
            _, dist, _ = trimesh.proximity.closest_point(meshes[int(value)], pts)
            assert dist.max() < 0.005, f"frame {i} instance {value}: {dist.max() * 1000:.1f} mm off its GT mesh"
            seen.add(int(value))
    assert len(seen) >= len(gt.objects) // 2 + 1


def test_gt_boxes_are_tight_yaw_boxes_around_their_meshes(exact_capture):
    for obj in load_ground_truth(exact_capture).objects:
        vertices = obj.load_mesh().vertices
        assert np.all(obj.obb.contains(vertices, margin=1e-3)), obj.id
        local = obj.obb.to_local(vertices)
        np.testing.assert_allclose(local.max(axis=0), obj.obb.extents / 2, atol=1e-3)  # tight on every side
        np.testing.assert_allclose(local.min(axis=0), -obj.obb.extents / 2, atol=1e-3)
        np.testing.assert_allclose(obj.obb.rotation[:, 2], [0, 0, 1], atol=1e-12)  # gravity-aligned
        assert obj.obb.extents[0] >= obj.obb.extents[1]  # +X along the longer horizontal side


def test_objects_rest_on_their_support(exact_capture):
    gt = load_ground_truth(exact_capture)
    by_id = {o.id: o for o in gt.objects}
    for obj in gt.objects:
        support = obj.extra["support"]
        top = 0.0 if support == "floor" else by_id[support].obb.center[2] + by_id[support].obb.extents[2] / 2
        on_board = support != "floor" and by_id[support].category == "shelf"  # items stand on its boards
        expected = obj.extra["support_z"] if on_board else top
        assert abs(obj.load_mesh().vertices[:, 2].min() - expected) < 0.005, obj.id
        assert abs(obj.extra["support_z"] - expected) < 1e-9 and expected <= top + 1e-9


def test_objects_do_not_intersect(exact_capture):
    gt = load_ground_truth(exact_capture)
    meshes = {o.id: o.load_mesh() for o in gt.objects}
    for a in gt.objects:
        samples, _ = trimesh.sample.sample_surface(meshes[a.id], 3000, seed=1)
        for b in gt.objects:
            if b is a or not np.any(b.obb.contains(samples, margin=0.002)):
                continue
            for part in meshes[b.id].split(only_watertight=True):
                inside = part.contains(samples)
                if inside.any():
                    depth = trimesh.proximity.signed_distance(part, samples[inside])
                    assert depth.max() < 0.001, f"{a.id} enters {b.id} by {depth.max() * 1000:.1f} mm"


def test_cluttered_scenes_have_touching_objects_and_items_on_tables():
    scene = build_scene("cluttered", 5)
    assert any(o.support != "floor" for o in scene.objects)
    floor = [o for o in scene.objects if o.support == "floor"]
    closest = []
    for a in floor:
        for b in floor:
            if a is not b:
                _, dist, _ = trimesh.proximity.closest_point(a.world_mesh(), b.world_mesh().vertices)
                closest.append(dist.min())
    assert min(closest) < 0.011  # pushed together: 0–1 cm gap


def test_rooms_have_a_chair_pushed_in_and_a_stool_under_a_table_touching_nothing():
    """Real rooms keep chairs pushed in under tables and stools under them (a perception rule once dropped
    exactly those): the generated rooms must have them, on the floor, clear of the table's real meshes, the
    chair's seat under the top and its back outside the top's footprint."""
    scene = build_scene("cluttered", 1, n_objects=5)
    by_id = {o.id: o for o in scene.objects}
    tucked = {o.category: o for o in scene.objects if o.tucked_under}
    assert {"chair", "stool"} <= set(tucked), [(o.id, o.tucked_under) for o in scene.objects]
    for obj in (tucked["chair"], tucked["stool"]):
        table, mesh = by_id[obj.tucked_under], obj.world_mesh()
        assert table.category in ("table", "desk")
        assert obj.support == "floor" and abs(mesh.vertices[:, 2].min()) < 1e-9  # rests on the floor
        # Under the top: what lies inside the table's footprint is below the top's underside.
        top = max(table.parts, key=lambda part: part.bounds[1][2])
        underside = table.pose[2, 3] + top.bounds[0][2]
        local = table.obb.to_local(mesh.vertices)
        inside_by = np.min(table.obb.extents[:2] / 2 - np.abs(local[:, :2]), axis=1)  # > 0: inside the footprint
        assert inside_by.max() > 0.1 and mesh.vertices[inside_by > 0, 2].max() < underside
        # Neither enters the other, measured on the real meshes both ways.
        table_mesh = table.world_mesh()
        for a, b in ((mesh, table_mesh), (table_mesh, mesh)):
            samples, _ = trimesh.sample.sample_surface(a, 4000, seed=1)
            assert not any(part.contains(samples).any() for part in b.split(only_watertight=True))
        _, distance, _ = trimesh.proximity.closest_point(table_mesh, trimesh.sample.sample_surface(mesh, 4000,
                                                                                                  seed=2)[0])
        assert distance.min() > 0.002


@pytest.mark.parametrize("n", [0, 1, 2, 4, 8, 16])
def test_exact_object_count_on_request(n):
    scene = build_scene("cluttered", 11, n_objects=n)
    assert len(scene.objects) == n
    assert len({o.id for o in scene.objects}) == n


def test_every_object_is_seen_in_several_frames(sparse):
    gt = load_ground_truth(sparse)
    shelves = {o.id for o in gt.objects if o.category == "shelf"}
    # Items inside a shelf facing away from every walkable view stay hidden; and the close-up walk
    # still misses one low object behind a tall one here (a known gap of walk_path, issue 9).
    barely = [o.id for o in gt.objects if o.extra["support"] not in shelves and o.extra["frames_visible"] < 2]
    assert len(barely) <= 1, barely


def test_same_seed_gives_identical_files(tmp_path):
    a = generate_scene("noisy", 7, tmp_path / "a", width=48, height=36, n_frames=3)
    b = generate_scene("noisy", 7, tmp_path / "b", width=48, height=36, n_frames=3)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files_a:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    c = generate_scene("noisy", 8, tmp_path / "c", width=48, height=36, n_frames=3)
    assert (c / "gt/scene_gt.json").read_bytes() != (a / "gt/scene_gt.json").read_bytes()


def test_noisy_tier_has_kinect_like_depth_and_pose_noise(noisy):
    capture, gt = _read(noisy), load_ground_truth(noisy)
    exact = gt.camera_poses()
    trans = [np.linalg.norm(f.T_world_cam[:3, 3] - T[:3, 3]) for f, T in zip(capture.frames, exact)]
    rot = [np.degrees(np.arccos(np.clip((np.trace(f.T_world_cam[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)))
           for f, T in zip(capture.frames, exact)]
    assert 0.003 < np.mean(trans) < 0.015 and 0.15 < np.mean(rot) < 0.8

    renderer = RaycastRenderer(build_scene("noisy", 2))
    residuals, depths, missing = [], [], []
    for frame, T in zip(capture.frames, exact):
        clean = renderer.render(frame.K, T, frame.width, frame.height).depth
        both = (clean > 0) & (frame.depth > 0)
        missing.append(np.mean((clean > 0) & (frame.depth == 0)))
        residuals.append((frame.depth - clean)[both])
        depths.append(clean[both])
    residuals, depths = np.concatenate(residuals), np.concatenate(depths)
    assert 0.005 < np.mean(missing) < 0.2  # holes at edges and grazing angles, not everywhere
    for lo, hi in [(1.0, 2.0), (2.0, 3.5)]:
        sel = (depths >= lo) & (depths < hi) & (np.abs(residuals) < 0.1)
        z = depths[sel]
        expected = np.sqrt(np.mean(depth_sigma(z) ** 2 + quantisation_step(z) ** 2 / 12 + 1e-3 ** 2 / 12))
        assert abs(np.std(residuals[sel]) / expected - 1) < 0.25, (lo, hi)


def test_failed_generation_leaves_nothing_behind(tmp_path, monkeypatch):
    monkeypatch.setenv("FIRE3D_BLENDER_PYTHON", str(tmp_path / "no-blender-here"))
    with pytest.raises(Fire3DError, match="Blender environment"):
        generate_scene("sparse", 0, tmp_path / "out", width=32, height=24, n_frames=2, renderer="cycles")
    assert list(tmp_path.iterdir()) == []


def test_command_line_writes_a_capture(tmp_path):
    from backend.eval.synth.__main__ import main

    assert main(["--tier", "cluttered", "--seed", "1", "-o", str(tmp_path / "c"), "--width", "40",
                 "--height", "30", "--frames", "2", "--objects", "4"]) == 0
    assert len(load_ground_truth(tmp_path / "c").objects) == 4
    assert len(read_capture(tmp_path / "c").frames) == 2  # passes the capture stage's validation too
    # An empty room (only background) is a valid benchmark scene as well.
    assert main(["--tier", "sparse", "--seed", "1", "-o", str(tmp_path / "e"), "--width", "40",
                 "--height", "30", "--frames", "2", "--objects", "0"]) == 0
    assert load_ground_truth(tmp_path / "e").objects == []
    assert set(np.unique(load_ground_truth(tmp_path / "e").instances(0))) <= {0, 1}


@pytest.mark.slow
def test_cycles_colours_line_up_with_the_raycast_render(tmp_path):
    ray = generate_scene("sparse", 4, tmp_path / "ray", width=64, height=48, n_frames=2)
    cyc = generate_scene("sparse", 4, tmp_path / "cyc", width=64, height=48, n_frames=2, renderer="cycles",
                         cycles_samples=8)
    a, b = _read(ray), _read(cyc)
    gt = load_ground_truth(cyc)
    for i, (fa, fb) in enumerate(zip(a.frames, b.frames)):
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(gt.instances(i), load_ground_truth(ray).instances(i))
        assert fb.rgb.std() > 8 and fb.rgb.mean() > 20  # lit, not a flat or black image
        # Same cameras: per-pixel chromaticity of Cycles follows the raycast's object colours.
        ca = fa.rgb.reshape(-1, 3).astype(float) + 1
        cb = fb.rgb.reshape(-1, 3).astype(float) + 1
        ca, cb = ca / ca.sum(1, keepdims=True), cb / cb.sum(1, keepdims=True)
        corr = np.corrcoef(ca[:, 0] - ca[:, 2], cb[:, 0] - cb[:, 2])[0, 1]
        assert corr > 0.6, corr


def test_camera_looking_straight_down_has_a_valid_pose():
    from backend.geometry import is_rigid, look_at

    T = look_at(np.array([1.0, 2.0, 1.5]), np.array([1.0, 2.0, 0.0]))
    assert is_rigid(T)
    assert np.allclose(T[:3, 2], [0, 0, -1])


def test_test_split_has_designs_the_dev_split_never_shows():
    from backend.eval.synth.designs import DESIGNS, SPLITS, design_split, split_of_seed

    dev, test = set(SPLITS["dev"].designs), set(SPLITS["test"].designs)
    only_test = test - dev
    assert {"spindle_chair", "bar_stool", "bench", "shapenet_chair_c", "shapenet_chair_d"} <= only_test
    assert sum(DESIGNS[n].seat for n in dev | test) >= 10
    assert all(design_split(n) == "test" for n in only_test)
    assert not set(SPLITS["dev"].seeds) & set(SPLITS["test"].seeds)
    assert split_of_seed(3) == "dev" and split_of_seed(1003) == "test"


def test_scan_tier_looks_like_a_fused_scan(tmp_path):
    from scipy.spatial import cKDTree

    path = generate_scene("scan", 4, tmp_path / "scan", width=160, height=120, n_frames=20)
    capture, gt = _read(path), load_ground_truth(path)
    assert json.loads((path / "gt" / "scene_gt.json").read_text())["tier"] == "scan"
    mesh = trimesh.util.concatenate([o.load_mesh() for o in gt.objects])
    surface = cKDTree(mesh.sample(40000, seed=0))
    distances = []
    for i, frame in enumerate(capture.frames):
        image = gt.instances(i)
        assert ((image > 0) == (frame.depth > 0)).all()  # every hit pixel is labelled, holes are not
        points, _, pixels = backproject(frame)
        on_object = image[pixels[:, 1], pixels[:, 0]] >= 2
        distances.append(surface.query(points[on_object])[0])
    distances = np.concatenate(distances)
    # the fused surface lies a few millimetres off the true one: noisy, not exact, not wrong
    assert len(distances) > 100
    assert 0.001 < np.median(distances) < 0.015


def test_the_same_scan_scene_comes_out_the_same_every_time(tmp_path):
    """A benchmark figure means something only if the seed fixes the scene: the fused mesh's vertex
    order changed run to run, and with it the jitter each vertex got (one test scene scored AP25 0.93
    on one run's capture and 0.77 on another's)."""
    first, second = (generate_scene("scan", 4, tmp_path / name, width=96, height=72, n_frames=12)
                     for name in ("a", "b"))
    for a in sorted((first / "depth").iterdir()):
        assert a.read_bytes() == (second / "depth" / a.name).read_bytes(), f"{a.name} differs"


def test_one_sided_tier_sees_the_room_from_one_side(tmp_path):
    path = generate_scene("one_sided", 1, tmp_path / "one", width=64, height=48, n_frames=12)
    capture = _read(path)
    forward = np.array([f.T_world_cam[:3, 2] for f in capture.frames])
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.ptp(heading) < np.radians(200)  # never the full loop a walk round the room gives
