"""A real scan: the hand-labelled Replica office0 mesh, rendered along a camera loop.

Both office chairs (a seat on a pedestal, fused to the floor in the scan) come out whole, one
object each. Skips without the shared data.
"""

import pytest

from backend.box_iou import box_iou_3d
from backend.capture import read_capture
from backend.capture.ground_truth import load_ground_truth
from backend.eval.replica import LOOPS, default_mesh, render_capture
from backend.perception import perceive


@pytest.fixture(scope="module")
def office(tmp_path_factory):
    mesh = default_mesh()
    if not mesh.is_file():
        pytest.skip(f"Replica office0 mesh not found at {mesh}")
    return render_capture(mesh, tmp_path_factory.mktemp("replica") / "office0", LOOPS[0], 160, 120, 30)


def test_every_chair_in_one_piece(office):
    gt = load_ground_truth(office)
    instances = perceive(read_capture(office))
    chairs = [o for o in gt.objects if o.category == "chair"]
    assert len(chairs) == 2
    found = set()
    for chair in chairs:
        over = [o for o in instances.objects if box_iou_3d(o.obb, chair.obb) > 0.05]
        assert len(over) == 1, f"{chair.id} came out as {len(over)} pieces"
        assert box_iou_3d(over[0].obb, chair.obb) > 0.5
        found.add(over[0].id)
    assert len(found) == 2, "the two chairs merged"
