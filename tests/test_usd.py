"""USD export: the stage read back with usd-core prim by prim, and its physics run in pybullet.

The scene is written by the real exporter (``write_scene(..., usd="usdc")``, the path of
``reconstruct --usd``); one object is then given a compound collision of two convex parts, and the
stage is written again by the real command (``python -m backend export usd``).
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, UsdPhysics, UsdShade  # noqa: E402

from backend.cli import main  # noqa: E402
from backend.export.gltf import TexturedMesh, write_mesh_glb  # noqa: E402
from backend.export.plain_asset import asset_from_mesh  # noqa: E402
from backend.export.scene_writer import load_object_glb, read_scene, write_scene  # noqa: E402


def _pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [x, y, z]
    return pose


def _on_floor(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    return mesh


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """Six objects on a floor slab (one of them L-shaped with two convex collision parts), with scene.usdc."""
    out = tmp_path_factory.mktemp("usd") / "scene"
    rng = np.random.default_rng(3)
    floor = trimesh.creation.box(extents=[5.0, 5.0, 0.1])
    floor.apply_translation([0, 0, 0.05])
    assets = [asset_from_mesh(floor, _pose(0, 0, 0, -0.1), "background", kind="background", texture_size=16)]
    low = _on_floor(trimesh.creation.box(extents=[0.6, 0.3, 0.2]))
    high = trimesh.creation.box(extents=[0.2, 0.3, 0.3])
    high.apply_translation([0.2, 0, 0.35])
    assets.append(asset_from_mesh(trimesh.util.concatenate([low, high]), _pose(-1, -1, 0.3), "obj_000",
                                  name="L shelf", color=(200, 60, 40), texture_size=32))
    for i in range(1, 6):
        extents = rng.uniform([0.2, 0.2, 0.15], [0.5, 0.4, 0.5])
        mesh = (trimesh.creation.cylinder(radius=extents[0] / 2, height=extents[2], sections=24) if i % 3 == 2
                else trimesh.creation.box(extents=extents))
        assets.append(asset_from_mesh(_on_floor(mesh), _pose(i % 3 - 1.0, i // 3 - 0.5, rng.uniform(-3, 3)),
                                      f"obj_{i:03d}", color=tuple(int(c) for c in rng.integers(40, 220, 3)),
                                      roughness=float(rng.uniform(0.3, 0.9)), metallic=0.2 * (i % 2),
                                      texture_size=32))
    write_scene(assets, out, engine="geometric", capture_info={"path": "/captures/usd_room", "frames": 0},
                timings={}, scene_glb=False, usd="usdc")
    assert (out / "scene.usdc").is_file() and (out / "textures").is_dir()

    # the L-shaped object collides as two convex boxes (DESIGN's convex_decomposition)
    manifest = json.loads((out / "scene.json").read_text())
    parts = []
    for k, part in enumerate((low, high)):
        rel = f"objects/obj_000_part{k}.glb"
        n = len(part.vertices)
        write_mesh_glb(out / rel, TexturedMesh(f"part{k}", part.vertices.astype(np.float32), part.faces,
                                               np.zeros((n, 2), np.float32), np.zeros((4, 4, 3), np.uint8),
                                               np.zeros((4, 4, 3), np.uint8)))
        parts.append(rel)
    manifest["objects"][1]["physics"].update(collision="convex_decomposition", collision_parts=parts)
    (out / "scene.json").write_text(json.dumps(manifest))
    assert main(["export", "usd", str(out), "--overwrite"]) == 0
    return out


def _texture_of(surface: UsdShade.Shader, input_name: str) -> tuple[UsdShade.Shader, str]:
    source, output, _ = surface.GetInput(input_name).GetConnectedSource()
    return UsdShade.Shader(source.GetPrim()), output


def _read_png(path: str) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _check_physics_material(collider: Usd.Prim, physics) -> None:
    material, _ = UsdShade.MaterialBindingAPI(collider).ComputeBoundMaterial("physics")
    api = UsdPhysics.MaterialAPI(material.GetPrim())
    assert material.GetPrim().HasAPI(UsdPhysics.MaterialAPI)
    assert api.GetStaticFrictionAttr().Get() == pytest.approx(physics.friction)
    assert api.GetDynamicFrictionAttr().Get() == pytest.approx(physics.friction)
    assert api.GetRestitutionAttr().Get() == pytest.approx(physics.restitution)


def test_stage_holds_every_object_with_its_mesh_material_and_physics(scene):
    stage = Usd.Stage.Open(str(scene / "scene.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    physics_scene = UsdPhysics.Scene(stage.GetPrimAtPath("/World/PhysicsScene"))
    assert tuple(physics_scene.GetGravityDirectionAttr().Get()) == (0, 0, -1)
    assert physics_scene.GetGravityMagnitudeAttr().Get() == pytest.approx(9.81)

    manifest = read_scene(scene)
    xforms = [p for p in stage.GetPrimAtPath("/World/Objects").GetChildren()]
    assert len(xforms) == len(manifest.objects) - 1
    by_id = {p.GetCustomDataByKey("fire3d:id"): p for p in xforms + [stage.GetPrimAtPath("/World/Background")]}
    assert set(by_id) == {o.id for o in manifest.objects}
    assert by_id["obj_000"].GetName() == "L_shelf"  # the display name made a valid prim name
    for entry in manifest.objects:
        prim = by_id[entry.id]
        world = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())).T
        np.testing.assert_allclose(world, entry.pose, atol=1e-9)

        glb = load_object_glb(scene / entry.mesh)
        mesh = UsdGeom.Mesh(next(c for c in prim.GetChildren() if c.IsA(UsdGeom.Mesh)))
        np.testing.assert_array_equal(np.asarray(mesh.GetPointsAttr().Get()), glb.vertices)
        np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), glb.faces.ravel())
        assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
        primvars = UsdGeom.PrimvarsAPI(mesh)
        normals, st = primvars.GetPrimvar("normals"), primvars.GetPrimvar("st")
        assert normals.GetInterpolation() == st.GetInterpolation() == UsdGeom.Tokens.vertex
        assert len(normals.Get()) == len(glb.vertices)
        np.testing.assert_allclose(np.asarray(st.Get()), np.c_[glb.uvs[:, 0], 1 - glb.uvs[:, 1]], atol=1e-7)

        material, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
        surface = material.ComputeSurfaceSource()[0]
        assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
        base, channel = _texture_of(surface, "diffuseColor")
        assert channel == "rgb" and base.GetInput("sourceColorSpace").Get() == "sRGB"
        resolved = base.GetInput("file").Get().resolvedPath
        assert Path(resolved).parent == scene / "textures"
        np.testing.assert_array_equal(_read_png(resolved), glb.base_color)
        for name, channel in (("roughness", "g"), ("metallic", "b")):
            mr, out = _texture_of(surface, name)
            assert out == channel and mr.GetInput("sourceColorSpace").Get() == "raw"
            np.testing.assert_array_equal(_read_png(mr.GetInput("file").Get().resolvedPath), glb.metallic_roughness)

        if entry.kind == "background":
            assert prim.GetPath() == Sdf.Path("/World/Background")
            assert not prim.HasAPI(UsdPhysics.RigidBodyAPI)  # a static collider
            assert UsdPhysics.MeshCollisionAPI(mesh).GetApproximationAttr().Get() == "none"
            _check_physics_material(mesh.GetPrim(), entry.physics)
            continue
        assert prim.HasAPI(UsdPhysics.RigidBodyAPI) and prim.HasAPI(UsdPhysics.MassAPI)
        assert UsdPhysics.MassAPI(prim).GetMassAttr().Get() == pytest.approx(entry.physics.mass_kg, rel=1e-6)
        if entry.physics.collision == "convex_decomposition":
            assert not mesh.GetPrim().HasAPI(UsdPhysics.CollisionAPI)
            parts = prim.GetChild("collision").GetChildren()
            assert len(parts) == len(entry.physics.collision_parts) == 2
            for part, rel in zip(parts, entry.physics.collision_parts):
                assert part.HasAPI(UsdPhysics.CollisionAPI)
                assert UsdPhysics.MeshCollisionAPI(part).GetApproximationAttr().Get() == "convexHull"
                assert UsdGeom.Imageable(part).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
                _check_physics_material(part, entry.physics)
                np.testing.assert_array_equal(np.asarray(UsdGeom.Mesh(part).GetPointsAttr().Get()),
                                              load_object_glb(scene / rel).vertices)
        else:
            assert mesh.GetPrim().HasAPI(UsdPhysics.CollisionAPI)
            assert UsdPhysics.MeshCollisionAPI(mesh).GetApproximationAttr().Get() == "convexHull"
            _check_physics_material(mesh.GetPrim(), entry.physics)


def test_usdz_packs_the_stage_and_its_textures(scene, tmp_path):
    target = tmp_path / "room.usdz"
    assert main(["export", "usd", str(scene), "-o", str(target)]) == 0
    stage = Usd.Stage.Open(str(target))
    shaders = [UsdShade.Shader(p) for p in stage.Traverse() if p.GetTypeName() == "Shader"
               and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture"]
    assert len(shaders) == 2 * len(read_scene(scene).objects)
    for shader in shaders:  # every texture resolves inside the package
        resolved = shader.GetInput("file").Get().resolvedPath
        assert resolved.startswith(str(target) + "[") and resolved.endswith(".png]")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["room.usdz"]  # nothing else left beside it


def test_export_refuses_to_replace_files_and_leaves_nothing_half_written(scene, tmp_path, capsys):
    target = tmp_path / "scene.usdc"
    target.write_text("the user's own stage")
    assert main(["export", "usd", str(scene), "-o", str(target)]) == 2
    assert "already exists" in capsys.readouterr().err and target.read_text() == "the user's own stage"
    (tmp_path / "textures").mkdir()
    (tmp_path / "textures" / "notes.txt").write_text("mine")
    assert main(["export", "usd", str(scene), "-o", str(target), "--overwrite"]) == 2
    assert "did not write" in capsys.readouterr().err and target.read_text() == "the user's own stage"
    assert main(["export", "usd", str(tmp_path), "-o", str(tmp_path / "x.usdc")]) == 2
    assert "no scene.json" in capsys.readouterr().err
    assert main(["export", "usd", str(scene), "-o", str(tmp_path / "x.obj")]) == 2
    assert "ends in" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.usdc", "textures"]


def test_exported_physics_holds_still_in_pybullet(scene):
    """pybullet built from what the USD says alone: >= 90 % of objects move < 2 cm in 2 s."""
    from backend.eval.usd_physics import read_bodies, simulate_usd

    gravity, bodies = read_bodies(scene / "scene.usdc")
    np.testing.assert_allclose(gravity, [0, 0, -9.81])
    assert sorted(bodies) == ["/World/Background/background"] + [f"/World/Objects/{n}" for n in
                                                      ["L_shelf"] + [f"object_{i:03d}" for i in range(1, 6)]]
    assert len(bodies["/World/Objects/L_shelf"]["colliders"]) == 2  # the compound's convex parts
    assert not bodies["/World/Background/background"]["dynamic"]  # a static collider of its own
    moved = [m.displacement_m for m in simulate_usd(scene / "scene.usdc", 2.0).values()]
    still = sum(m < 0.02 for m in moved)
    print(f"USD physics in pybullet: {still}/{len(moved)} objects moved < 2 cm in 2 s (largest {max(moved):.4f} m)")
    assert len(moved) == 6 and still >= 0.9 * len(moved), f"displacements (m): {np.round(moved, 4)}"
