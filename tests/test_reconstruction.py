"""Complete textured objects from a benchmark capture: geometry, textures, batching, atomicity."""

from dataclasses import replace

import numpy as np
import pytest
import trimesh
from conftest import GT_SMALL, decomposing_processes, terminal_signals

from backend.config import load_config
from backend.errors import Cancelled
from backend.job import Job
from backend.pipeline import run_reconstruction


@pytest.fixture(scope="module")
def perceived(small_capture):
    """Capture and ground-truth instances, the input of the reconstruction stage."""
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.perception import PerceptionConfig
    from backend.perception.ground_truth import instances_from_ground_truth
    from backend.perception.pipeline import fuse

    capture = read_capture(small_capture)
    return capture, instances_from_ground_truth(capture, fuse(capture, PerceptionConfig()),
                                                load_ground_truth(small_capture))


def _objects(scene_dir):
    from backend.export.scene_writer import load_object_glb, read_scene

    manifest = read_scene(scene_dir)
    return [(e, load_object_glb(scene_dir / e.mesh)) for e in manifest.objects]


def test_meshes_are_closed_solids_inside_their_boxes(scene_dir):
    objects = _objects(scene_dir)
    assert sum(e.kind == "object" for e, _ in objects) == 4
    for entry, tm in objects:
        # Welding undoes the vertex copies made along UV seams; the surface itself must be closed.
        mesh = trimesh.Trimesh(tm.vertices, tm.faces, process=True)
        assert mesh.is_watertight, entry.id
        assert mesh.is_winding_consistent, entry.id
        assert mesh.volume > 0, entry.id
        if entry.kind == "object":
            assert len(tm.faces) <= 5000
            ext = np.asarray(entry.obb.extents)
            v = np.asarray(tm.vertices)
            # Object frame: origin at the bottom centre of the box.
            assert np.all(np.abs(v[:, :2]) <= ext[:2] / 2 + 0.02), entry.id
            assert v[:, 2].min() >= -0.02 and v[:, 2].max() <= ext[2] + 0.02, entry.id


def test_meshing_a_box_cut_field_stays_inside_the_box():
    """The reconstruction intersects each field with its box (geometric.py); the mesher must not undo that.

    A noisy field cut by a box whose faces lie on sample rows is full of one-sample-thick sheets on
    the faces, where the QEF vertex is ill-posed: it once landed up to a voxel outside (a sofa arm 3 cm).
    """
    import fire3d_native

    voxel, dims = 0.03, (24, 20, 16)
    origin = np.array([-0.345, -0.285, -0.06], np.float32)
    half, top = np.array([0.255, 0.195]), 0.3  # faces on samples 3, 20 (x), 3, 16 (y), 2, 12 (z)
    axes = [origin[a] + np.arange(dims[a]) * voxel for a in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    q = np.c_[np.abs(p[:, :2]) - half, np.maximum(-p[:, 2], p[:, 2] - top)]
    box = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    for seed in range(4):
        field = np.random.default_rng(seed).normal(0, voxel, len(p))
        sdf = np.maximum(field, box).astype(np.float32).reshape(dims)
        [(v, f)] = fire3d_native.mesh_sdf([sdf], origin[None], np.array([voxel], np.float32), device="cpu")
        assert len(f) > 0
        out = max((np.abs(v[:, :2]) - half).max(), -v[:, 2].min(), v[:, 2].max() - top)
        assert out < 0.01 * voxel, f"seed {seed}: a vertex {out / voxel:.2f} voxel outside the box"


def test_textures_have_no_unfilled_texels(scene_dir):
    for entry, tm in _objects(scene_dir):
        size = tm.base_color.shape[0]  # fitted to the capture, at most the configured size
        assert tm.base_color.shape[:2] == (size, size) and size & (size - 1) == 0
        assert 128 <= size <= (512 if entry.kind == "object" else 2048)
        # Unfilled texels would be pure black; no capture colour in the synthetic rooms is.
        assert not np.any(np.all(tm.base_color == 0, axis=-1)), entry.id
        assert np.all(tm.metallic_roughness[..., 1] > 0), entry.id


def test_objects_match_ground_truth_shape(small_capture, scene_dir):
    from backend.eval.reconstruction import evaluate_scene, summarise

    summary = summarise([evaluate_scene(small_capture, scene_dir)])
    assert summary["objects matched"] == 4
    # A tiny 160×120, 24-frame capture: looser than the benchmark's 1.5 cm at 320×240.
    assert summary["chamfer_cm"] < 2.5
    assert summary["F1@5cm"] > 0.8
    assert summary["psnr_db"] > 20


def test_batched_and_one_at_a_time_fields_are_identical(perceived):
    from backend.reconstruction.geometric import reconstruct_objects

    capture, instances = perceived
    batched = reconstruct_objects(capture, instances)
    for b, inst in enumerate(instances.objects):
        single = reconstruct_objects(capture, replace(instances, instances=[inst]))
        sdf_b, attr_b = batched.grid(b)
        sdf_s, attr_s = single.grid(0)
        np.testing.assert_array_equal(sdf_b, sdf_s)
        np.testing.assert_array_equal(attr_b, attr_s)


def test_batched_and_one_at_a_time_meshes_and_textures_are_identical(perceived):
    from backend.meshing.assets import MeshingConfig, build_assets
    from backend.reconstruction.geometric import reconstruct_objects

    capture, instances = perceived
    cfg = MeshingConfig(texture_size=256)
    batched, _ = build_assets(capture, reconstruct_objects(capture, instances), None, cfg)
    for inst, asset in zip(instances.objects, batched):
        [single], _ = build_assets(capture, reconstruct_objects(capture, replace(instances, instances=[inst])),
                                   None, cfg)
        np.testing.assert_array_equal(asset.vertices, single.vertices)
        np.testing.assert_array_equal(asset.faces, single.faces)
        np.testing.assert_array_equal(asset.base_color, single.base_color)
        np.testing.assert_array_equal(asset.metallic_roughness, single.metallic_roughness)


def test_cancelled_job_leaves_nothing(small_capture, tmp_path):
    out = tmp_path / "scene"
    job = Job()
    calls = []

    def cancel_after_a_few_reports(stage, fraction, message):
        calls.append(stage)
        if len(calls) > 6:
            job.token.cancel()

    job.progress = cancel_after_a_few_reports
    with pytest.raises(Cancelled):
        run_reconstruction(small_capture, out, load_config(GT_SMALL), job)
    assert len(calls) == 7, calls
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    assert decomposing_processes() == []  # the V-HACD children the job started are gone


def test_exported_scene_stays_put_under_gravity(scene_dir):
    from backend.eval.physics_check import simulate_scene

    motion = simulate_scene(scene_dir, seconds=2.0)
    assert motion
    still = [m.displacement_m < 0.02 for m in motion.values()]
    assert np.mean(still) >= 0.9, {k: round(m.displacement_m, 3) for k, m in motion.items()}


def test_ctrl_c_leaves_no_partial_output(small_capture, tmp_path, repo_root):
    import signal
    import subprocess
    import sys

    out = tmp_path / "scene"
    proc = subprocess.Popen([sys.executable, "-m", "backend", "reconstruct", str(small_capture), "-o", str(out),
                             "--gt-perception", "--texture-size", "512"],
                            cwd=repo_root, stderr=subprocess.PIPE, text=True, preexec_fn=terminal_signals)
    # Interrupt once the job is past perception and working on the objects.
    for line in proc.stderr:
        if "reconstruction:" in line or "meshing:" in line:
            break
    proc.send_signal(signal.SIGINT)
    proc.stderr.read()
    assert proc.wait(timeout=120) == 130
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.realdata
def test_icl_living_room_reconstructs_to_separate_closed_objects(shared_data, repo_root):
    """ICL-NUIM living room: the real-data smoke test. The preview is kept for a person to look at."""
    from backend.export.preview import render_preview

    out = repo_root / "build" / "test-output" / "icl_scene"
    scene_json = run_reconstruction(shared_data / "icl_livingroom1", out,
                                    load_config({"max_frames": 40, "texture_size": 512}), overwrite=True)
    preview = render_preview(scene_json.parent, repo_root / "build" / "test-output" / "icl_preview.png")
    assert preview.is_file()
    objects = _objects(scene_json.parent)
    things = [(e, tm) for e, tm in objects if e.kind == "object"]
    assert 4 <= len(things) <= 30
    room = next(e for e, _ in objects if e.kind == "background").obb
    for entry, tm in things:
        mesh = trimesh.Trimesh(tm.vertices, tm.faces, process=True)
        assert mesh.is_watertight and mesh.volume > 0, entry.id
        assert np.all(np.asarray(entry.obb.extents) <= np.asarray(room.extents) + 0.1), entry.id
        assert np.asarray(entry.obb.extents).max() >= 0.05, entry.id


def test_normals_are_smooth_across_uv_seams(scene_dir):
    """Copies of a vertex made by UV charts carry the closed surface's normal: no faceted seams."""
    for entry, tm in _objects(scene_dir):
        assert tm.normals is not None, entry.id
        _, first, inverse = np.unique(tm.vertices, axis=0, return_index=True, return_inverse=True)
        np.testing.assert_allclose(tm.normals, tm.normals[first][inverse.ravel()], atol=1e-6, err_msg=entry.id)
