"""Seen vs guessed: every object's GLB marks which vertices a camera saw (``_OBSERVED``), scene.json
gives the observed share, and the benchmark scores the two parts apart."""


import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree


def _objects(scene_dir):
    from backend.export.scene_writer import load_object_glb, read_scene

    return [(e, load_object_glb(scene_dir / e.mesh)) for e in read_scene(scene_dir).objects]


def test_every_glb_marks_seen_and_guessed_vertices(scene_dir):
    from backend.meshing.observed import observed_share

    for entry, mesh in _objects(scene_dir):
        assert mesh.observed is not None and mesh.observed.shape == (len(mesh.vertices),)
        assert set(np.unique(mesh.observed)) <= {0.0, 1.0}
        assert entry.observed_share == pytest.approx(observed_share(mesh.vertices, mesh.faces, mesh.observed),
                                                     abs=1e-4)
        if entry.kind == "object":
            assert 0.05 < entry.observed_share < 0.95, entry.id  # some sides seen, some completed
            # The underside rests on the floor: no camera can have seen it.
            underside = (mesh.vertices[:, 2] < 0.005) & (mesh.normals[:, 2] < -0.9)
            assert underside.any() and not mesh.observed[underside].any(), entry.id


def test_seen_surface_lies_on_the_real_object(small_capture, scene_dir):
    """What is marked seen is where the real object is; the guessed part is where completion went wrong."""
    from backend.capture.ground_truth import load_ground_truth
    from backend.geometry import transform_points

    gt = load_ground_truth(small_capture)
    seen_d, guessed_d = [], []
    for entry, mesh in _objects(scene_dir):
        if entry.kind != "object":
            continue
        world = transform_points(entry.pose, mesh.vertices)
        gt_obj = min(gt.objects, key=lambda o: np.linalg.norm(np.asarray(o.obb.center) - entry.obb.center))
        samples = trimesh.sample.sample_surface(gt_obj.load_mesh(), 20000, seed=0)[0]
        d, _ = cKDTree(samples).query(world)
        seen_d.append(d[mesh.observed == 1])
        guessed_d.append(d[mesh.observed == 0])
    seen_d, guessed_d = np.concatenate(seen_d), np.concatenate(guessed_d)
    assert np.median(seen_d) < 0.01
    assert np.percentile(seen_d, 90) < np.percentile(guessed_d, 90)


def test_benchmark_reports_chamfer_of_observed_and_guessed_parts(small_capture, scene_dir):
    from backend.eval.reconstruction import evaluate_scene, summarise

    summary = summarise([evaluate_scene(small_capture, scene_dir)])
    assert np.isfinite(summary["chamfer_observed_cm"]) and np.isfinite(summary["chamfer_guessed_cm"])
    assert summary["chamfer_observed_cm"] < summary["chamfer_guessed_cm"]
    assert 0 < summary["observed_share"] < 1
