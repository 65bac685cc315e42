"""Perception trusts the levelled floor of an RGB-only capture: a table top seen from above is a table.

Photos aimed down at a table (the kitchen photo set) show nothing of the floor. Levelling tells the table top
from a floor by the points below it and puts the floor one table height under it; fusion then drops most of
those points (each was seen by one view), so perception alone would see a bounding horizontal plane and call
it the floor. Here the frames show only the table top and what stands on it, as fusion leaves them.
"""

import numpy as np
from raycast_room import RaycastRoom, intrinsics

from backend.box_iou import box_iou_3d
from backend.capture.types import Capture
from backend.geometry import OBB, look_at
from backend.perception import perceive

TABLE = ((-0.8, -0.5, 0.70), (0.8, 0.5, 0.74))
ITEMS = [((-0.25, -0.15, 0.74), (0.15, 0.1, 0.98)), ((0.35, 0.05, 0.74), (0.6, 0.3, 0.86))]
RGB_ONLY = {"poses": "sfm", "depth": "mvs",
            "scale": {"source": "camera_height", "floor_plane_found": False, "floor": "table_top", "factor": 1.0}}


def _table_seen_from_above(estimated: dict | None) -> Capture:
    scene = RaycastRoom([TABLE, *ITEMS])
    K = intrinsics(160, 120)
    poses = [look_at((0.9 * np.cos(a), 0.7 * np.sin(a), 1.45), (0.0, 0.0, 0.74))
             for a in np.linspace(0, 2 * np.pi, 10, endpoint=False)]
    return Capture(frames=[scene.render(T, K, 160, 120) for T in poses], up=np.array([0.0, 0.0, 1.0]),
                   source="table-photos", estimated=estimated)


def _box(lo, hi) -> OBB:
    lo, hi = np.asarray(lo), np.asarray(hi)
    return OBB.from_yaw((lo + hi) / 2, 0.0, hi - lo)


def test_an_rgb_only_table_seen_from_above_is_an_object_with_its_items_apart():
    instances = perceive(_table_seen_from_above(RGB_ONLY))
    objects = instances.objects
    # The table top stands on the levelled floor (its legs unseen), so its box reaches down to z = 0, and its
    # score is not cut for the space under it that no frame saw (no frame saw the floor at all).
    table = max(objects, key=lambda o: box_iou_3d(o.obb, _box((-0.8, -0.5, 0.0), (0.8, 0.5, 0.74))))
    assert box_iou_3d(table.obb, _box((-0.8, -0.5, 0.0), (0.8, 0.5, 0.74))) > 0.75
    assert table.score > 0.9
    for lo, hi in ITEMS:
        item = max(objects, key=lambda o: box_iou_3d(o.obb, _box(lo, hi)))
        assert item.id != table.id and box_iou_3d(item.obb, _box(lo, hi)) > 0.6
        assert item.support == table.id


def test_without_the_levelled_floor_the_same_table_top_is_taken_for_the_floor():
    # The same frames as an RGB-D capture: nothing says where the floor is, so the lowest bounding plane is it.
    instances = perceive(_table_seen_from_above(None))
    assert all(o.obb.extents[:2].max() < 1.0 for o in instances.objects)
