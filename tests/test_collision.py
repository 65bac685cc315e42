"""Convex pieces for concave objects whose hull would reach into a neighbour (backend.export.collision)."""

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import decomposing_processes

from backend.export.collision import VhacdWorkers, convex_pieces, overlapping_concave, voxel_pieces
from backend.export.physics import welded_mesh
from backend.export.plain_asset import asset_from_mesh
from backend.geometry import transform_points
from backend.job import Cancelled, CancelToken, Job


def standing(extents, x=0.0, z=0.0) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents).apply_translation([x, 0.0, z + extents[2] / 2])


def desk() -> trimesh.Trimesh:
    """A top on two side panels: its convex hull is a solid block, the space under the top is free."""
    return trimesh.boolean.union([standing([1.2, 0.6, 0.04], z=0.71), standing([0.04, 0.6, 0.72], x=-0.58),
                                  standing([0.04, 0.6, 0.72], x=0.58)], engine="manifold")


def pose(x=0.0, y=0.0, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])[:3, :3]
    T[:3, 3] = [x, y, 0.0]
    return T


def scene(stool_x: float):
    floor = asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(), "background", kind="background")
    floor.pose[2, 3] = -0.1
    return [floor, asset_from_mesh(desk(), pose(yaw=0.3), "obj_000"),
            asset_from_mesh(standing([0.35, 0.35, 0.45]), pose(stool_x, 0.02, 0.5), "obj_001"),
            asset_from_mesh(standing([0.3, 0.3, 0.3]), pose(2.0, 2.0), "obj_002")]


def zero_offsets(assets):
    return {a.id: np.zeros(3) for a in assets}


def welded(assets):
    return {a.id: welded_mesh(a.vertices, a.faces) for a in assets if a.kind == "object"}


def test_only_the_desk_whose_hull_holds_the_stool_is_decomposed():
    tucked = scene(stool_x=0.05)
    assert overlapping_concave(tucked, zero_offsets(tucked), welded(tucked)) == ["obj_000"]  # the stool is its own hull
    apart = scene(stool_x=1.5)
    assert overlapping_concave(apart, zero_offsets(apart), welded(apart)) == []  # nothing to fight: every hull stays


def box_in_front_of_desk(reach_m: float):
    """A desk and a box on the floor in front of it, ``reach_m`` under its top (in its hull, not its mesh)."""
    floor = asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(), "background", kind="background")
    floor.pose[2, 3] = -0.1
    return [floor, asset_from_mesh(desk(), pose(), "obj_000"),
            asset_from_mesh(standing([0.3, 0.3, 0.3]), pose(0.0, 0.3 + 0.15 - reach_m), "obj_001")]


def test_a_desk_whose_hull_only_grazes_the_box_in_front_keeps_its_hull_and_the_box_is_nudged_out(tmp_path):
    from backend.eval.physics_check import simulate_scene
    from backend.export.scene_writer import read_scene, write_scene

    deep = box_in_front_of_desk(0.05)
    assert overlapping_concave(deep, zero_offsets(deep), welded(deep)) == ["obj_000"]
    grazing = box_in_front_of_desk(0.007)
    assert overlapping_concave(grazing, zero_offsets(grazing), welded(grazing)) == []
    written = write_scene(grazing, tmp_path / "scene", engine="geometric", capture_info={"path": "x", "frames": 1},
                          timings={}, scene_glb=False)
    entries = {e.id: e for e in read_scene(written).objects}
    assert entries["obj_000"].physics.collision == "convex_hull"
    box = entries["obj_001"]
    assert box.physics.glued_to is None and 0.007 <= box.settle_offset_m[1] < 0.012  # out of the hull, no further
    moved = {k: m.displacement_m for k, m in simulate_scene(written, seconds=2.0).items()}
    assert max(moved.values()) < 0.02, moved


@pytest.mark.parametrize("decompose", [voxel_pieces, convex_pieces], ids=["voxel", "vhacd"])
def test_the_desks_pieces_cover_it_and_leave_the_stools_space_free(decompose):
    assets = scene(stool_x=0.05)
    desk_asset, stool = assets[1], assets[2]
    (pieces,) = decompose([welded_mesh(desk_asset.vertices, desk_asset.faces)])
    assert 2 <= len(pieces) <= 32 and all(p.is_convex and p.is_watertight for p in pieces)
    # every part of the desk is inside some piece (within a voxel)
    samples = trimesh.sample.sample_surface(trimesh.Trimesh(desk_asset.vertices, desk_asset.faces), 2000, seed=0)[0]
    inside = np.max([trimesh.proximity.signed_distance(p, samples) for p in pieces], axis=0)
    assert inside.min() > -0.02
    # and no piece reaches more than a voxel or two into the stool under it
    stool_points = transform_points(np.linalg.inv(desk_asset.pose),
                                    transform_points(stool.pose, trimesh.sample.volume_mesh(
                                        trimesh.Trimesh(stool.vertices, stool.faces), 3000)))
    depth = np.max([trimesh.proximity.signed_distance(p, stool_points) for p in pieces], axis=0)
    assert depth.max() < 0.03


def test_a_cancelled_decomposition_stops_and_leaves_no_child_process():
    assets = scene(stool_x=0.05)
    token = CancelToken()
    threading.Timer(0.5, token.cancel).start()
    with pytest.raises(Cancelled):
        convex_pieces([welded_mesh(assets[1].vertices, assets[1].faces)] * 4, resolution=400000, job=Job(token=token))
    assert decomposing_processes() == []


@pytest.mark.skipif(sys.platform != "linux", reason="finds the children through /proc")
def test_children_started_ahead_give_the_same_pieces_replace_one_that_died_and_are_gone_after():
    desk_asset = scene(stool_x=0.05)[1]
    desk_mesh = welded_mesh(desk_asset.vertices, desk_asset.faces)
    (expected,) = convex_pieces([desk_mesh])
    with VhacdWorkers(2) as workers:
        started = sorted(decomposing_processes())
        assert len(started) == 2
        first = workers.decompose([desk_mesh], 50000)
        os.kill(started[0], signal.SIGKILL)  # a child dies between two calls
        while Path(f"/proc/{started[0]}/stat").read_text().split(") ")[1][0] != "Z":
            time.sleep(0.01)
        second = workers.decompose([desk_mesh, desk_mesh], 50000)
    for pieces in [first[0], *second]:
        assert [p.vertices.tolist() for p in pieces] == [p.vertices.tolist() for p in expected]
    assert decomposing_processes() == []


@pytest.mark.parametrize("decompose", [True, False])
def test_an_exported_desk_over_a_stool_stays_put_only_with_its_pieces(tmp_path, decompose):
    from backend.eval.physics_check import simulate_scene
    from backend.export.config import PhysicsConfig
    from backend.export.scene_writer import read_scene, write_scene

    written = write_scene(scene(stool_x=0.05), tmp_path / "scene", engine="geometric",
                          capture_info={"path": "x", "frames": 1}, timings={}, scene_glb=False,
                          physics=PhysicsConfig(decompose_overlapping=decompose))
    objects = read_scene(written).objects
    collision = {e.id: e.physics.collision for e in objects}
    assert collision == {"background": "mesh", "obj_000": "convex_decomposition" if decompose else "convex_hull",
                         "obj_001": "convex_hull", "obj_002": "convex_hull"}
    glued = {e.id: e.physics.glued_to for e in objects}
    if decompose:  # the stool stands free under the desk's pieces
        assert glued == {"background": None, "obj_000": None, "obj_001": None, "obj_002": None}
    else:  # the desk's hull fills the stool's space: too deep to push, so the stool is glued to the desk
        assert glued == {"background": None, "obj_000": ["obj_001"], "obj_001": ["obj_000"], "obj_002": None}
    moved = {k: m.displacement_m for k, m in simulate_scene(written, seconds=2.0).items()}
    assert max(moved.values()) < 0.02, moved


def two_legged_table() -> trimesh.Trimesh:
    """A table top on only its two near legs: how it comes back when no camera saw the far ones."""
    top = standing([1.0, 0.6, 0.04], z=0.71)
    legs = [standing([0.05, 0.05, 0.72]).apply_translation([sx * 0.45, -0.26, 0.0]) for sx in (-1, 1)]
    return trimesh.boolean.union([top, *legs], engine="manifold")


def test_a_table_seen_standing_on_two_legs_stands_on_its_footprint(tmp_path):
    from backend.eval.physics_check import simulate_scene
    from backend.export.collision import tips_over
    from backend.export.config import PhysicsConfig
    from backend.export.scene_writer import read_scene, write_scene

    table = two_legged_table()
    assert tips_over(table, table.extents)
    whole = trimesh.boolean.union([table, standing([0.05, 0.05, 0.72]).apply_translation([0.45, 0.26, 0.0]),
                                   standing([0.05, 0.05, 0.72]).apply_translation([-0.45, 0.26, 0.0])],
                                  engine="manifold")
    box = standing([0.3, 0.3, 0.3])
    assert not tips_over(whole, whole.extents)
    assert not tips_over(box, box.extents)

    floor = asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(), "background", kind="background")
    floor.pose[2, 3] = -0.1
    for stand in (True, False):
        written = write_scene([floor, asset_from_mesh(table, pose(yaw=0.4), "obj_000")], tmp_path / str(stand),
                              engine="geometric", capture_info={"path": "x", "frames": 1}, timings={},
                              scene_glb=False, physics=PhysicsConfig(stand_on_footprint=stand))
        (entry,) = [e for e in read_scene(written).objects if e.kind == "object"]
        moved = simulate_scene(written, seconds=2.0)["obj_000"].displacement_m
        if stand:
            assert entry.physics.collision == "convex_decomposition" and len(entry.physics.collision_parts) == 1
            assert moved < 0.02
        else:
            assert moved > 0.1  # as reconstructed, it falls on its face


@pytest.mark.parametrize("on_a_tray", [False, True])
def test_a_three_legged_table_under_a_heavy_box_on_its_bare_corner_stands_on_its_footprint(tmp_path, on_a_tray):
    """Seen on a scan-like room in Blender: a table whose right legs came back as one stands on three, and
    a heavy box glued over a right corner moved the pair's centre of mass off that triangle;
    the table tipped and everything on it slid off. What rests on an object counts towards its tipping."""
    from backend.eval.physics_check import simulate_scene
    from backend.export.collision import tips_over
    from backend.export.scene_writer import read_scene, write_scene

    top = standing([1.0, 0.6, 0.04], z=0.71)
    legs = [standing([0.05, 0.05, 0.72]).apply_translation([x, y, 0.0])
            for x, y in ((-0.45, -0.26), (-0.45, 0.26), (0.45, 0.0))]  # the right pair seen as one
    table = trimesh.boolean.union([top, *legs], engine="manifold")
    assert not tips_over(table, table.extents, mass_kg=2.0)
    assert tips_over(table, table.extents, mass_kg=2.0, load=[(np.array([0.4, 0.22]), 6.0)])

    floor = asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(), "background", kind="background")
    floor.pose[2, 3] = -0.1
    box = asset_from_mesh(standing([0.3, 0.3, 0.3]), pose(0.3, 0.15), "obj_001")
    box.pose[2, 3] = 0.77 if on_a_tray else 0.75
    items = [box]
    if on_a_tray:  # the box's weight reaches the table through what it stands on
        tray = asset_from_mesh(standing([0.4, 0.4, 0.02]), pose(0.28, 0.12), "obj_002")
        tray.pose[2, 3] = 0.75
        items.append(tray)
    written = write_scene([floor, asset_from_mesh(table, pose(), "obj_000"), *items], tmp_path / "scene",
                          engine="geometric", capture_info={"path": "x", "frames": 1}, timings={}, scene_glb=False)
    entry = next(e for e in read_scene(written).objects if e.id == "obj_000")
    assert entry.physics.collision == "convex_decomposition" and len(entry.physics.collision_parts) == 1
    moved = {k: m.displacement_m for k, m in simulate_scene(written, seconds=2.0).items()}
    assert max(moved.values()) < 0.02, moved


@pytest.mark.parametrize("decomposition", ["vhacd", "voxel"])
def test_a_two_legged_table_over_a_stool_keeps_its_pieces_and_stands_on_its_footprint(tmp_path, decomposition):
    """Decomposed because the stool stands under it, and tipping as seen: its pieces get pads under
    its box's corners, so it neither falls on its face nor fills the stool's space."""
    from backend.eval.physics_check import simulate_scene
    from backend.export.config import PhysicsConfig
    from backend.export.scene_writer import read_scene, write_scene

    floor = asset_from_mesh(standing([6.0, 6.0, 0.1]), pose(), "background", kind="background")
    floor.pose[2, 3] = -0.1
    assets = [floor, asset_from_mesh(two_legged_table(), pose(), "obj_000"),
              asset_from_mesh(standing([0.35, 0.35, 0.45]), pose(0.0, 0.05), "obj_001")]
    written = write_scene(assets, tmp_path / "scene", engine="geometric", capture_info={"path": "x", "frames": 1},
                          timings={}, scene_glb=False, physics=PhysicsConfig(decomposition=decomposition))
    entries = {e.id: e for e in read_scene(written).objects}
    assert entries["obj_000"].physics.collision == "convex_decomposition"
    assert len(entries["obj_000"].physics.collision_parts) >= 6  # its pieces and four pads
    assert entries["obj_001"].physics.glued_to is None  # the stool stands free under it
    moved = {k: m.displacement_m for k, m in simulate_scene(written, seconds=2.0).items()}
    assert max(moved.values()) < 0.02, moved


def test_without_glue_a_hull_only_desk_throws_its_stool_out(tmp_path):
    """physics.glue off: nothing holds the stool in the desk's hull, and the solver throws them apart."""
    from backend.eval.physics_check import simulate_scene
    from backend.export.config import PhysicsConfig
    from backend.export.scene_writer import read_scene, write_scene

    written = write_scene(scene(stool_x=0.05), tmp_path / "scene", engine="geometric",
                          capture_info={"path": "x", "frames": 1}, timings={}, scene_glb=False,
                          physics=PhysicsConfig(decompose_overlapping=False, glue=False))
    assert all(e.physics.glued_to is None for e in read_scene(written).objects)
    moved = {k: m.displacement_m for k, m in simulate_scene(written, seconds=2.0).items()}
    assert max(moved.values()) > 0.05, moved
