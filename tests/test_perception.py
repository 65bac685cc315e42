"""Geometric perception on small ray-cast rooms and the benchmark's file round trip.

Rooms are 160×120 with a handful of frames so the whole file runs in well under a minute.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from perception_scenes import box_mesh, iou_best, render_room, table_meshes

from backend.box_iou import box_iou_3d
from backend.capture.types import Capture
from backend.perception import perceive


def boxes(instances, min_score=0.0):
    return [o.obb for o in instances.objects if o.score >= min_score]


def owner(instances, gt_box):
    """The predicted object with the best IoU to ``gt_box``."""
    return max(instances.objects, key=lambda o: box_iou_3d(o.obb, gt_box))


def test_touching_objects_are_separated():
    objects = [([box_mesh([0.6, 0.3, 0.25], [0.5, 0.4, 0.5], 0.3)], [0.8, 0.2, 0.2]),
               ([box_mesh([0.62, 0.32, 0.65], [0.3, 0.25, 0.3], 0.3)], [0.8, 0.25, 0.2]),   # stacked on it
               ([box_mesh([-0.4, 0.8, 0.3], [0.6, 0.3, 0.6])], [0.6, 0.2, 0.6]),
               ([box_mesh([0.02, 0.75, 0.2], [0.24, 0.3, 0.4])], [0.6, 0.25, 0.6])]         # pushed against it
    capture, gt = render_room(objects, n_frames=10)
    instances = perceive(capture)
    found = [owner(instances, g) for g in gt]
    assert len({o.id for o in found}) == len(gt), "two touching objects came out as one"
    for g in gt:
        assert iou_best(boxes(instances), g) > 0.5
    assert found[1].support == found[0].id  # the stacked box rests on the lower one


def test_table_with_items_kept_whole_and_separate():
    objects = [(table_meshes([0.0, 0.0], [1.2, 0.7], 0.75, 0.2), [0.5, 0.35, 0.2]),
               ([box_mesh([-0.2, 0.05, 0.85], [0.2, 0.15, 0.2], 0.5)], [0.5, 0.35, 0.2]),  # same colour as the table
               ([box_mesh([0.3, -0.1, 0.80], [0.12, 0.1, 0.1])], [0.9, 0.9, 0.2])]
    capture, gt = render_room(objects, n_frames=10)
    instances = perceive(capture)
    table, *items = [owner(instances, g) for g in gt]
    assert box_iou_3d(table.obb, gt[0]) > 0.75, "the table lost its legs or top"
    assert table.obb.extents[2] == pytest.approx(0.75, abs=0.05)
    assert table.support == "background"
    for item, g in zip(items, gt[1:], strict=True):
        assert item.id != table.id
        assert box_iou_3d(item.obb, g) > 0.5
        assert item.support == table.id
    assert len(instances.objects) == 3


def test_default_threshold_leaves_out_pieces_that_cannot_stand():
    """A thin pole standing alone on the floor (what is left of a lamp whose shade went unseen)
    scores below ``perception.min_score``: by default only the box comes out; at 0, both."""
    from dataclasses import replace

    from backend.perception import PerceptionConfig

    objects = [([box_mesh([0.5, 0.3, 0.25], [0.5, 0.4, 0.5])], [0.8, 0.2, 0.2]),
               ([box_mesh([-0.6, -0.4, 0.45], [0.05, 0.05, 0.9])], [0.2, 0.6, 0.8])]
    capture, gt = render_room(objects, n_frames=10)
    config = PerceptionConfig()
    default = perceive(capture, config)
    everything = perceive(capture, replace(config, min_score=0.0))
    assert len(default.objects) == 1 and iou_best(boxes(default), gt[0]) > 0.5
    assert iou_best(boxes(everything), gt[1]) > 0.25
    assert max(o.score for o in everything.objects) == max(o.score for o in default.objects)


def test_room_without_objects_is_all_background():
    capture, _ = render_room([], n_frames=6)
    instances = perceive(capture)
    assert instances.background is not None
    assert len(instances.background.point_indices) > 0.95 * len(instances.points)
    assert boxes(instances, 0.5) == []


def test_single_object_box_within_5_cm():
    capture, gt = render_room([([box_mesh([0.3, -0.2, 0.3], [0.6, 0.4, 0.6], 0.7)], [0.2, 0.5, 0.8])], n_frames=8)
    instances = perceive(capture)
    assert len(instances.objects) == 1
    obb = instances.objects[0].obb
    assert np.abs(obb.center - gt[0].center).max() < 0.05
    assert np.abs(obb.extents - gt[0].extents).max() < 0.05
    assert obb.extents[0] >= obb.extents[1]  # +X along the longer side
    assert instances.objects[0].support == "background"


def test_one_frame_capture():
    capture, gt = render_room([([box_mesh([0.3, 0.3, 0.25], [0.5, 0.5, 0.5])], [0.8, 0.4, 0.1])], n_frames=12)
    one = Capture(frames=[capture.frames[0]], up=capture.up, source="one frame")
    instances = perceive(one)
    assert instances.background is not None
    assert len(instances.objects) == 1
    assert iou_best(boxes(instances), gt[0]) > 0.5  # two of its sides are in view


def test_heavy_depth_noise():
    objects = [([box_mesh([0.6, 0.3, 0.25], [0.5, 0.4, 0.5], 0.3)], [0.8, 0.2, 0.2]),
               ([box_mesh([-0.5, 0.6, 0.3], [0.6, 0.4, 0.6])], [0.2, 0.6, 0.3]),
               ([box_mesh([-0.3, -0.6, 0.2], [0.4, 0.4, 0.4], 0.6)], [0.2, 0.3, 0.8])]
    capture, gt = render_room(objects, n_frames=10, noise=0.01)  # 1 % of depth: 2-3 cm at room range
    instances = perceive(capture)
    assert instances.background is not None
    assert all(iou_best(boxes(instances, 0.5), g) > 0.25 for g in gt)
    assert len(boxes(instances, 0.5)) <= 6  # noise does not shatter the objects


def test_perceive_command_writes_a_scene_the_benchmark_reads(tmp_path, repo_root):
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.eval.perception import (
        Prediction,
        evaluate_scene,
        prediction_from_instances,
        prediction_from_scene,
    )
    from backend.eval.synth import generate_scene
    from backend.export.scene_writer import read_scene
    from backend.perception.config import PerceptionConfig
    from backend.perception.pipeline import fuse, perceive_cloud

    capture_dir = generate_scene("sparse", 3, tmp_path / "capture", width=128, height=96, n_frames=10, n_objects=3)
    out = tmp_path / "scene"
    subprocess.run([sys.executable, "-m", "backend", "perceive", str(capture_dir), "-o", str(out)],
                   cwd=repo_root, check=True, capture_output=True)
    manifest = read_scene(out)
    assert sum(o.kind == "background" for o in manifest.objects) == 1
    assert (out / "topdown.png").stat().st_size > 0
    scene = json.loads((out / "scene.json").read_text())
    assert all(0 <= o["confidence"] <= 1 for o in scene["objects"])

    capture = read_capture(capture_dir)
    gt = load_ground_truth(capture_dir)
    from_files = prediction_from_scene(out)
    direct = prediction_from_instances(perceive(capture))
    assert len(from_files.boxes) == len(direct.boxes)
    assert np.array_equal(from_files.labels, direct.labels)
    assert np.allclose([b.center for b in from_files.boxes], [b.center for b in direct.boxes], atol=1e-6)

    # A prediction made of the ground truth itself scores (almost) perfectly.
    cloud = fuse(capture, PerceptionConfig())
    labels = np.zeros(len(cloud), int)  # the GT instance value at each point's pixel
    for f in np.unique(cloud.frame):
        sel = cloud.frame == f
        labels[sel] = gt.instances(int(f))[cloud.pixel[sel, 1], cloud.pixel[sel, 0]]
    values = [o.instance_value for o in gt.objects]
    perfect = Prediction([o.obb for o in gt.objects], np.ones(len(values)), cloud.points,
                         np.array([values.index(v) if v in values else -1 for v in labels]))
    result = evaluate_scene(capture, gt, perfect, "perfect")
    assert result.true_positive[0.5].all()
    # (2 cm voxels at 128×96 cap the pixel IoU of a small object's rim; the mean stays high.)
    assert result.object_ious.mean() > 0.7
    assert perceive_cloud(cloud).background is not None


def test_icl_living_room(shared_data):
    from backend.capture import read_capture
    from backend.capture.types import CaptureConfig

    capture = read_capture(shared_data / "icl_livingroom1", CaptureConfig(max_frames=60, resize=320))
    instances = perceive(capture)
    assert instances.background is not None
    objects = [o for o in instances.objects if o.score >= 0.5]
    # the first 60 frames see the chair, the cabinet, the vase on it and maybe more; never one
    # blob, never shattered
    assert 3 <= len(objects) <= 25
    # nothing seen there stands taller than 1.2 m: the curtain and the window's posts are structure
    assert all(o.obb.extents[2] < 1.2 for o in instances.objects), [o.obb.extents for o in instances.objects]
    bg = instances.points[instances.background.point_indices]
    room = bg.max(axis=0) - bg.min(axis=0)
    for o in objects:
        assert o.obb.extents.max() >= 0.05, o.obb.extents  # no speck
        assert np.all(o.obb.extents[:2] <= room[:2].max()) and o.obb.extents[2] <= room[2]
    # the floor is background: almost nothing of the objects lies at floor height away from them
    floor = np.quantile(bg[:, 2], 0.02)
    assert np.mean(np.abs(bg[:, 2] - floor) < 0.05) > 0.2


def test_box_quantiles_are_numpys_bit_for_bit():
    from backend.perception.boxes import quantiles

    rng = np.random.default_rng(0)
    for n in [*range(1, 30), 1000]:
        values = rng.normal(size=(n, 2))
        values[: n // 3] = np.round(values[: n // 3], 1)  # ties
        for qs in ([0.01, 0.99], [0.995], [0.0, 0.5, 1.0]):
            assert np.array_equal(quantiles(values, qs), np.quantile(values, qs, axis=0))
            assert np.array_equal(quantiles(values[:, 0], qs), np.quantile(values[:, 0], qs))


def test_a_tall_thin_slab_is_structure_whatever_its_width_and_furniture_is_not():
    """A curtain panel however narrow it comes out (ICL's was 0.36-0.5 m wide as the levelling moved
    by 0.1°) hangs: structure. A floor lamp, a bookshelf and a low screen are not."""
    from backend.perception.structure import tall_and_narrow

    rng = np.random.default_rng(0)

    def box(lo, hi, n=3000):
        return rng.uniform(lo, hi, (n, 3))

    for width in (0.36, 0.5, 1.2):
        assert tall_and_narrow(box((0, 0, 0), (width, 0.09, 1.42)))
    assert tall_and_narrow(box((0, 0, 0), (0.08, 0.08, 2.0)))  # a window post
    angle = rng.uniform(0, 2 * np.pi, 2000)
    radius = 0.15 * np.sqrt(rng.uniform(0, 1, 2000))
    base = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(0, 0.02, 2000)])
    lamp = np.vstack([base, box((-0.01, -0.01, 0), (0.01, 0.01, 1.6), 500), box((-0.2, -0.2, 1.4), (0.2, 0.2, 1.7))])
    assert not tall_and_narrow(lamp)
    assert not tall_and_narrow(box((0, 0, 0), (0.8, 0.3, 1.8)))  # a bookshelf
    assert not tall_and_narrow(box((0, 0, 0), (1.0, 0.05, 1.0)))  # a screen, not that tall


@pytest.mark.parametrize("under", ["stool", "bin", "chair"])
def test_an_object_standing_under_a_table_is_no_piece_of_it(under):
    """A reviewer's find: with nested boxes suppressed, a stool or a bin standing free under a table, or a
    chair tucked under it, lay mostly inside the table's box and was dropped as a duplicate. They touch
    nothing of the table and nothing of it is built right over them: they stay objects."""
    from backend.eval.synth import furniture

    things = {"stool": [box_mesh([0.35, -0.15, 0.225], [0.36, 0.36, 0.45])],
              "bin": [box_mesh([0.4, -0.12, 0.2], [0.33, 0.33, 0.40])]}
    if under == "chair":
        from perception_scenes import model_meshes

        things["chair"] = model_meshes(furniture.chair(np.random.default_rng(1)), (0.3, -0.3))
    objects = [(table_meshes([0.0, 0.0], [1.4, 0.8], 0.75), [0.5, 0.35, 0.2]), (things[under], [0.2, 0.5, 0.8])]
    capture, gt = render_room(objects, n_frames=10)
    instances = perceive(capture)
    found = [owner(instances, g) for g in gt]
    assert found[0].id != found[1].id
    assert box_iou_3d(found[1].obb, gt[1]) > 0.5


def test_flat_item_on_a_shelf_board_scores_like_a_compact_one():
    """Dev sparse s2: a flat 24 × 8 × 6 cm box on a shelf's board, 65 points as few frames saw it, scored
    0.31 (not compact: its height is a quarter of its length) and was left out. A small item the board
    holds is real with few points, flat or not; the same piece that nothing holds is not."""
    from backend.geometry import OBB
    from backend.perception import PerceptionConfig
    from backend.perception.boxes import score_instance
    from backend.perception.support import small_item

    box = OBB.from_yaw([0.0, 0.0, 0.45], 0.0, [0.24, 0.08, 0.06])
    assert small_item(box, 65, 0.02)
    threshold = PerceptionConfig().min_score
    assert score_instance(65, box, 3.0, 4.0, held=True, item=True) >= threshold
    assert score_instance(65, box, 3.0, 4.0, held=False, item=True) < threshold
