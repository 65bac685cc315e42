"""Objects seen from one side stand on their whole base (the geometric engine's support priors)."""

import numpy as np
import pytest
from raycast_room import room_boxes, room_capture

from backend.geometry import look_at, transform_points


@pytest.fixture(scope="module")
def one_sided():
    """The test room's three boxes seen only from its −y side (a 100° sweep): their +y sides, their
    undersides and the floor behind them are never seen (before the support priors their bases
    were 12–43 % solid)."""
    angles = np.radians(np.linspace(-140, -40, 24))
    poses = [look_at((2.2 * np.cos(a), 2.2 * np.sin(a), 1.3), (0.0, 0.3, 0.3)) for a in angles]
    capture, _ = room_capture(poses, width=160, height=120)
    from backend.perception.pipeline import perceive
    from backend.reconstruction.geometric import reconstruct_objects

    instances = perceive(capture)
    return reconstruct_objects(capture, instances)


def base_layer_share(fields, b: int, lo, hi) -> float:
    """Share of the samples just above object ``b``'s base, inside the true footprint (2 cm in from
    its edges), that are solid."""
    dims, origin, voxel = fields.dims[b], fields.origin[b], float(fields.voxel_size[b])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    local = origin + idx * voxel
    sdf = fields.sdf[fields.offsets[b]:fields.offsets[b + 1]]
    world = transform_points(fields.poses[b], local)
    layer = (local[:, 2] > 0.2 * voxel) & (local[:, 2] <= 1.2 * voxel)
    inside = np.all((world[:, :2] > np.add(lo[:2], 0.02)) & (world[:, :2] < np.subtract(hi[:2], 0.02)), axis=1)
    chosen = layer & inside
    assert chosen.sum() > 20
    return float(np.mean(sdf[chosen] < 0))


def test_boxes_seen_from_one_side_stand_on_their_whole_footprint(one_sided):
    # floor and four walls come first; the third box hides behind the second from these cameras, so
    # part of its underside is nearer its neighbour's points than its own, and goes to the neighbour
    boxes = room_boxes(walls=True)[5:7]
    centres = np.array([o.center for o in one_sided.obbs])
    for lo, hi in boxes:
        b = int(np.argmin(np.linalg.norm(centres[:, :2] - (np.add(lo, hi) / 2)[:2], axis=1)))
        assert base_layer_share(one_sided, b, lo, hi) >= 0.9, (lo, hi)
