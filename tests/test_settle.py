"""Settle pass: exported scenes rest on their supports without overlaps and stay put in a simulator."""

import numpy as np
import pytest
import trimesh

from backend.eval.physics_check import simulate_scene
from backend.export.plain_asset import asset_from_mesh
from backend.export.scene_writer import read_scene, write_scene
from backend.export.settle import settle_scene
from backend.geometry import transform_points

TOLERANCE_M = 0.005


def standing_box(extents) -> trimesh.Trimesh:
    return trimesh.creation.box(extents).apply_translation([0.0, 0.0, extents[2] / 2])


def table(width=1.2, depth=0.7, height=0.75, top=0.04, leg=0.05) -> trimesh.Trimesh:
    """A top on four legs (five closed boxes), origin at the bottom centre."""
    parts = [standing_box([width, depth, top]).apply_translation([0, 0, height - top])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(standing_box([leg, leg, height - top]).apply_translation(
                [sx * (width - leg) / 2, sy * (depth - leg) / 2, 0.0]))
    return trimesh.util.concatenate(parts)


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, z]
    return T


def room_asset(style: str = "shell"):
    """A 5 × 5 m room, floor at z = 0, inner wall faces at x, y = ±2.5: either a closed shell
    facing inwards, or (as the reconstruction builds it) a solid union of floor and wall slabs."""
    if style == "shell":
        room = standing_box([5.0, 5.0, 2.5])
        room.invert()
    else:
        slabs = [standing_box([5.4, 5.4, 0.1]).apply_translation([0, 0, -0.1])]
        for axis in (0, 1):
            for side in (-1, 1):
                extents = [5.4, 5.4, 2.6]
                extents[axis] = 0.2
                centre = [0.0, 0.0, -0.1]
                centre[axis] = side * 2.6
                slabs.append(standing_box(extents).apply_translation(centre))
        room = trimesh.boolean.union(slabs, engine="manifold").apply_translation([0, 0, 0.1])
    return asset_from_mesh(room, pose(0.0, 0.0, -0.1 if style == "slabs" else 0.0), "background", kind="background")


def world_mesh(asset, offset) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(transform_points(asset.pose, asset.vertices.astype(np.float64)) + offset, asset.faces)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def penetration(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Deepest point of either mesh's surface inside the other, metres (measured independently
    of the settle pass, on a denser sampling)."""
    if np.any(a.bounds[0] > b.bounds[1]) or np.any(b.bounds[0] > a.bounds[1]):
        return 0.0
    depth = 0.0
    for inner, outer in ((a, b), (b, a)):
        points = np.vstack([inner.vertices, trimesh.sample.sample_surface(inner, 4000, seed=1)[0]])
        depth = max(depth, float(trimesh.proximity.signed_distance(outer, points).max()))
    return depth


@pytest.mark.parametrize("style", ["shell", "slabs"])
def test_floating_box_drops_and_sunk_box_rises(style):
    assets = [room_asset(style),
              asset_from_mesh(standing_box([0.4, 0.3, 0.3]), pose(0.5, 0.0, 0.10, 0.3), "obj_000"),
              asset_from_mesh(standing_box([0.4, 0.3, 0.3]), pose(-0.5, 0.0, -0.05, -0.7), "obj_001")]
    offsets = settle_scene(assets).offsets
    np.testing.assert_allclose(offsets["obj_000"], [0.0, 0.0, -0.10], atol=1e-4)
    np.testing.assert_allclose(offsets["obj_001"], [0.0, 0.0, 0.05], atol=1e-4)
    np.testing.assert_array_equal(offsets["background"], np.zeros(3))


def test_interpenetrating_boxes_are_pushed_apart_a_little():
    big = asset_from_mesh(standing_box([0.6, 0.5, 0.5]), pose(0.0, 0.0, 0.0), "obj_000")
    small = asset_from_mesh(standing_box([0.4, 0.3, 0.3]), pose(0.47, 0.05, 0.0, 0.2), "obj_001")
    assets = [room_asset(), big, small]
    before = penetration(world_mesh(big, 0), world_mesh(small, 0))
    assert before > 0.04
    offsets = settle_scene(assets).offsets
    assert penetration(world_mesh(big, offsets["obj_000"]), world_mesh(small, offsets["obj_001"])) <= TOLERANCE_M
    np.testing.assert_array_equal(offsets["obj_000"], np.zeros(3))  # the smaller one moves
    assert abs(offsets["obj_001"][2]) < 1e-4  # sideways only, it stays on the floor
    assert np.linalg.norm(offsets["obj_001"]) < before + 0.02  # and not much further than needed


@pytest.mark.parametrize("style", ["shell", "slabs"])
def test_object_pushed_out_of_a_wall(style):
    crate = asset_from_mesh(standing_box([0.4, 0.3, 0.3]), pose(2.4, 0.0, 0.0), "obj_000")  # wall at x = 2.5
    offsets = settle_scene([room_asset(style), crate]).offsets
    assert world_mesh(crate, offsets["obj_000"]).bounds[1, 0] <= 2.5 + TOLERANCE_M
    assert offsets["obj_000"][0] > -0.15


def test_box_on_a_table_stays_on_the_table():
    furniture = asset_from_mesh(table(), pose(0.0, 0.0, 0.01, 0.5), "obj_000")
    book = asset_from_mesh(standing_box([0.25, 0.18, 0.04]), pose(0.1, 0.1, 0.78, 1.0), "obj_001")
    offsets = settle_scene([room_asset(), furniture, book]).offsets
    np.testing.assert_allclose(offsets["obj_000"], [0.0, 0.0, -0.01], atol=1e-4)
    np.testing.assert_allclose(offsets["obj_001"], [0.0, 0.0, 0.75 - 0.78], atol=1e-4)  # onto the top at 0.75


def clutter() -> list:
    """A room with the usual reconstruction errors: hovering, sinking, overlapping, stacked."""
    return [room_asset(),
            asset_from_mesh(table(), pose(0.0, 0.0, 0.03, 0.2), "obj_000"),
            asset_from_mesh(standing_box([0.3, 0.2, 0.05]), pose(0.1, -0.05, 0.80, 0.9), "obj_001"),
            asset_from_mesh(standing_box([0.6, 0.5, 0.45]), pose(1.5, 1.0, -0.04), "obj_002"),
            asset_from_mesh(standing_box([0.45, 0.4, 0.4]), pose(1.5, 1.5, 0.0, 0.3), "obj_003"),
            asset_from_mesh(trimesh.creation.cylinder(0.15, 0.35).apply_translation([0, 0, 0.175]),
                            pose(-1.5, 1.0, 0.06), "obj_004"),
            asset_from_mesh(standing_box([0.9, 0.4, 1.8]), pose(-1.8, -1.5, 0.0, 0.1), "obj_005"),
            asset_from_mesh(standing_box([0.4, 0.4, 0.4]), pose(-1.0, -1.5, 0.02), "obj_006"),
            asset_from_mesh(standing_box([0.35, 0.35, 0.3]), pose(-1.0, -1.5, 0.44, 0.5), "obj_007")]


def test_exported_scene_stays_put_in_a_rigid_body_simulation(tmp_path):
    assets = clutter()
    settled = write_scene(assets, tmp_path / "settled", engine="geometric", capture_info={"path": "x", "frames": 1},
                          timings={}, scene_glb=False)
    manifest = read_scene(settled)
    placed = {e.id: world_mesh(a, e.settle_offset_m) for a, e in zip(assets, manifest.objects)}
    ids = [a.id for a in assets if a.kind == "object"]
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            assert penetration(placed[a], placed[b]) <= TOLERANCE_M, (a, b)

    motions = simulate_scene(settled, seconds=2.0)
    assert set(motions) == set(ids)
    still = [m.displacement_m < 0.02 for m in motions.values()]
    assert np.mean(still) >= 0.9, {k: round(m.displacement_m, 4) for k, m in motions.items()}
    assert min(m.end_min_z_m for m in motions.values()) > -TOLERANCE_M  # nothing falls through the floor

    raw = write_scene(assets, tmp_path / "raw", engine="geometric", capture_info={"path": "x", "frames": 1},
                      timings={}, settle=False, scene_glb=False)
    unsettled = simulate_scene(raw.parent, seconds=2.0)
    assert max(m.displacement_m for m in unsettled.values()) > 0.03  # the pass is what keeps the scene still


def test_an_item_through_a_shelf_board_is_not_ratcheted_up_round_after_round():
    """Each round's drop starts from where the item was seen: it may be raised onto a board by at
    most a quarter of its height, however many rounds the overlap with the shelf takes."""
    from backend.export.settle import MAX_SINK_FRACTION

    boards = [standing_box([0.8, 0.3, 0.02]).apply_translation([0, 0, z]) for z in (0.0, 0.3, 0.6)]
    sides = [standing_box([0.02, 0.3, 0.62]).apply_translation([x, 0, 0]) for x in (-0.39, 0.39)]
    shelf = asset_from_mesh(trimesh.boolean.union(boards + sides, engine="manifold"), pose(), "obj_000")
    item = asset_from_mesh(standing_box([0.3, 0.2, 0.7]), pose(0.0, 0.0, 0.25), "obj_001")
    offsets = settle_scene([room_asset(), shelf, item]).offsets
    assert offsets["obj_001"][2] <= MAX_SINK_FRACTION * 0.7 + 1e-6  # it went 0.37 m up when rises added up


def test_a_slab_standing_on_the_edge_of_a_seat_is_perched_a_book_on_a_table_is_not():
    seat = asset_from_mesh(standing_box([0.5, 0.5, 0.45]), pose(), "obj_000")
    back = asset_from_mesh(standing_box([0.45, 0.05, 0.5]), pose(0.0, 0.26, 0.46), "obj_001")  # 1.5 cm on the seat
    furniture = asset_from_mesh(table(), pose(2.0, 0.0, 0.0), "obj_002")
    book = asset_from_mesh(standing_box([0.25, 0.18, 0.04]), pose(2.1, 0.1, 0.76), "obj_003")
    settled = settle_scene([room_asset(), seat, back, furniture, book])
    assert settled.perched == [("obj_001", "obj_000")]
    np.testing.assert_allclose(settled.offsets["obj_001"], [0.0, 0.0, -0.01], atol=1e-4)  # set down on the seat


def test_an_exported_back_perched_on_its_seat_is_glued_to_it_and_stays_put(tmp_path):
    seat = asset_from_mesh(standing_box([0.5, 0.5, 0.45]), pose(), "obj_000")
    back = asset_from_mesh(standing_box([0.45, 0.05, 0.5]), pose(0.0, 0.26, 0.46), "obj_001")
    written = write_scene([room_asset(), seat, back], tmp_path / "scene", engine="geometric",
                          capture_info={"path": "x", "frames": 1}, timings={}, scene_glb=False)
    glued = {e.id: e.physics.glued_to for e in read_scene(written).objects}
    assert glued == {"background": None, "obj_000": ["obj_001"], "obj_001": ["obj_000"]}
    motions = simulate_scene(written, seconds=2.0)
    assert max(m.displacement_m for m in motions.values()) < 0.02, motions


def test_a_glued_pair_is_a_fixed_joint_in_the_usd_stage(tmp_path):
    pxr = pytest.importorskip("pxr")
    from backend.export.usd import write_usd

    seat = asset_from_mesh(standing_box([0.5, 0.5, 0.45]), pose(), "obj_000")
    back = asset_from_mesh(standing_box([0.45, 0.05, 0.5]), pose(0.0, 0.26, 0.46), "obj_001")
    written = write_scene([room_asset(), seat, back], tmp_path / "scene", engine="geometric",
                          capture_info={"path": "x", "frames": 1}, timings={}, scene_glb=False)
    stage = pxr.Usd.Stage.Open(str(write_usd(written.parent, tmp_path / "scene.usda")))
    joints = [p for p in stage.Traverse() if p.IsA(pxr.UsdPhysics.FixedJoint)]
    assert len(joints) == 1
    joint = pxr.UsdPhysics.FixedJoint(joints[0])
    bodies = [str(t) for t in joint.GetBody0Rel().GetTargets() + joint.GetBody1Rel().GetTargets()]
    assert [stage.GetPrimAtPath(b).GetCustomDataByKey("fire3d:id") for b in bodies] == ["obj_000", "obj_001"]
    # the joint holds the back where it rests on the seat: its frame in the seat's is the back's pose
    np.testing.assert_allclose(joint.GetLocalPos0Attr().Get(), [0.0, 0.26, 0.45], atol=2e-3)


def test_a_mesh_and_its_unwrapped_copy_settle_alike():
    """The physics plan is made before unwrapping, a plan made by write_scene after it: both weld the
    same closed surface, so they settle a scene to the same offsets."""
    from backend.export.physics import welded_mesh
    from backend.meshing.uv import box_charts

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.2).apply_translation([0.0, 0.0, 0.21])
    vertices, faces = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)
    vertex_map, split_faces, _, _ = box_charts(vertices, faces, 256)
    assert len(vertex_map) > len(vertices)  # the seams split vertices
    closed, unwrapped = welded_mesh(vertices, faces), welded_mesh(vertices[vertex_map], split_faces)
    np.testing.assert_array_equal(closed.vertices, unwrapped.vertices)
    np.testing.assert_array_equal(closed.faces, unwrapped.faces)
