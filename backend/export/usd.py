"""A scene folder as one USD stage with UsdPhysics rigid bodies (usd-core).

```
/World                         Xform, the default prim (upAxis Z, metersPerUnit 1, kilogramsPerUnit 1)
  PhysicsScene                 UsdPhysics.Scene: gravity −Z, 9.81 m/s²
  Objects/<name>               Xform placed by the object's pose; RigidBodyAPI + MassAPI (scene.json's mass)
    <name>                     Mesh in the object frame: primvars:normals, primvars:st; CollisionAPI +
                               MeshCollisionAPI (convexHull, boundingCube, ...)
    collision/part_<k>         only for convex_decomposition with parts: one invisible convex-hull collider each
  Joints/<a>_<b>               UsdPhysics.FixedJoint for each glued pair (scene.json glued_to)
  Background                   Xform + Mesh "background": a static collider (no rigid body) with approximation "none"
  Looks/<name>                 UsdPreviewSurface: diffuseColor from the base-colour texture (sRGB), roughness
                               and metallic from the G and B channels of the metallic-roughness texture (raw)
  PhysicsMaterials/<name>      UsdPhysics MaterialAPI: friction (static = dynamic) and restitution
```

Textures are PNGs in ``textures/`` beside the stage (asset paths relative to it), or packed
into a ``.usdz``. The mesh is the GLB's, unchanged: the same vertices (split along UV seams),
faces (counter-clockwise seen from outside: USD's default right-handed orientation) and
normals. glTF's UV origin is the top-left texel and USD's the bottom-left, so st = (u, 1 − v).
"""

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from backend.errors import Fire3DError
from backend.export.gltf import PngCache
from backend.export.manifest import SceneObject, glued_pairs
from backend.export.scene_writer import load_object_glb, read_scene

try:
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade, UsdUtils, Vt
except ImportError as exc:  # said when a stage is to be written, with the fix
    _PXR_MISSING: ImportError | None = exc
else:
    _PXR_MISSING = None

GRAVITY_M_S2 = 9.81
APPROXIMATION = {"convex_hull": "convexHull", "convex_decomposition": "convexDecomposition", "box": "boundingCube",
                 "mesh": "none"}
"""scene.json's ``collision`` as UsdPhysics.MeshCollisionAPI's ``physics:approximation``."""
STAGE_SUFFIXES = (".usdc", ".usda", ".usd", ".usdz")
TEXTURE_SUFFIXES = ("_base_color.png", "_metallic_roughness.png")
"""Ends of the texture file names (``textures/<prim name><suffix>``): nothing else there is ever replaced."""


def prim_names(objects: list[SceneObject]) -> dict[str, str]:
    """A valid, unique USD prim name per object id, from its display name."""
    names, used = {}, set()
    for entry in objects:
        base = Tf.MakeValidIdentifier(entry.name or entry.id)
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}_{k}"
        used.add(name)
        names[entry.id] = name
    return names


def _define_mesh(stage, path: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
                 uvs: np.ndarray | None = None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vertices))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, dtype=np.int32).ravel()))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([vertices.min(axis=0), vertices.max(axis=0)])))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # triangles as they are, never subdivided
    primvars = UsdGeom.PrimvarsAPI(mesh)
    if normals is not None:
        primvars.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32)))
    if uvs is not None:
        st = np.ascontiguousarray(np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1), dtype=np.float32)
        primvars.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec2fArray.FromNumpy(st))
    return mesh


def _preview_material(stage, path: str, base_color_file: str, metallic_roughness_file: str):
    """UsdPreviewSurface fed by the two textures through one st primvar reader."""
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    surface.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, f"{path}/st_reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    def texture(name: str, file: str, colour_space: str):
        shader = UsdShade.Shader.Define(stage, f"{path}/{name}")
        shader.CreateIdAttr("UsdUVTexture")
        shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
        shader.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colour_space)
        shader.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
        for wrap in ("wrapS", "wrapT"):  # the GLBs' sampler: CLAMP_TO_EDGE
            shader.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set("clamp")
        return shader

    base = texture("BaseColorTexture", base_color_file, "sRGB")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        base.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    mr = texture("MetallicRoughnessTexture", metallic_roughness_file, "raw")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).ConnectToSource(
        mr.CreateOutput("g", Sdf.ValueTypeNames.Float))
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).ConnectToSource(
        mr.CreateOutput("b", Sdf.ValueTypeNames.Float))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material


def _physics_material(stage, path: str, friction: float, restitution: float):
    material = UsdShade.Material.Define(stage, path)
    api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    api.CreateStaticFrictionAttr(float(friction))
    api.CreateDynamicFrictionAttr(float(friction))
    api.CreateRestitutionAttr(float(restitution))
    return material


def _collider(prim, approximation: str, physics_material) -> None:
    UsdPhysics.CollisionAPI.Apply(prim)
    UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(approximation)
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(physics_material, UsdShade.Tokens.weakerThanDescendants,
                                                 "physics")


def _write_stage(scene_dir: Path, stage_path: Path, texture_dir: str = "textures") -> None:
    """Write the stage and its textures (``texture_dir`` beside it)."""
    manifest = read_scene(scene_dir)
    names = prim_names(manifest.objects)
    stage = Usd.Stage.CreateNew(str(stage_path))
    if stage is None:
        raise Fire3DError(f"cannot create the USD stage {stage_path}: give a writable path.", code="bad_output")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    world.GetPrim().SetCustomDataByKey("fire3d:engine", manifest.engine)
    physics_scene = UsdPhysics.Scene.Define(stage, "/World/PhysicsScene")
    physics_scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    physics_scene.CreateGravityMagnitudeAttr(GRAVITY_M_S2)
    UsdGeom.Scope.Define(stage, "/World/Looks")
    UsdGeom.Scope.Define(stage, "/World/PhysicsMaterials")
    UsdGeom.Xform.Define(stage, "/World/Objects")

    pngs = PngCache()
    (stage_path.parent / texture_dir).mkdir(exist_ok=True)
    for entry in manifest.objects:
        name = names[entry.id]
        glb = load_object_glb(scene_dir / entry.mesh)
        files = []
        for suffix, image in zip(TEXTURE_SUFFIXES, (glb.base_color, glb.metallic_roughness)):
            rel = f"{texture_dir}/{name}{suffix}"
            (stage_path.parent / rel).write_bytes(pngs.get(image, f"{entry.mesh} texture"))
            files.append(f"./{rel}")
        path = "/World/Background" if entry.kind == "background" else f"/World/Objects/{name}"
        xform = UsdGeom.Xform.Define(stage, path)
        xform.AddTransformOp().Set(Gf.Matrix4d(np.asarray(entry.pose, dtype=np.float64).T.tolist()))
        prim = xform.GetPrim()
        prim.SetCustomDataByKey("fire3d:id", entry.id)
        # the mesh prim carries the object's name too: importers that merge an Xform with its only
        # Mesh child (Blender's) name the object after the mesh
        mesh = _define_mesh(stage, f"{path}/{name}", glb.vertices, glb.faces, glb.normals, glb.uvs)
        look = _preview_material(stage, f"/World/Looks/{name}", *files)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(look)
        body = entry.physics
        physics_material = _physics_material(stage, f"/World/PhysicsMaterials/{name}", body.friction,
                                             body.restitution)
        if body.dynamic:
            UsdPhysics.RigidBodyAPI.Apply(prim)
            UsdPhysics.MassAPI.Apply(prim).CreateMassAttr(float(body.mass_kg))
        if body.collision == "convex_decomposition" and body.collision_parts:
            # one convex hull per piece; the visible mesh itself does not collide
            UsdGeom.Scope.Define(stage, f"{path}/collision")
            for k, part_file in enumerate(body.collision_parts):
                part = load_object_glb(scene_dir / part_file)
                part_mesh = _define_mesh(stage, f"{path}/collision/part_{k}", part.vertices, part.faces)
                part_mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)  # a collider, not for rendering
                _collider(part_mesh.GetPrim(), "convexHull", physics_material)
        else:
            _collider(mesh.GetPrim(), APPROXIMATION[body.collision] if body.dynamic else "none", physics_material)
    _glue_joints(stage, manifest.objects, names)
    stage.GetRootLayer().Save()


def _glue_joints(stage, objects: list[SceneObject], names: dict[str, str]) -> None:
    """scene.json ``glued_to`` as UsdPhysics fixed joints under /World/Joints (a joint's bodies do not
    collide with each other, UsdPhysics' default), each holding the second body where it is in the first's frame."""
    poses = {e.id: np.asarray(e.pose, dtype=np.float64) for e in objects}
    pairs = glued_pairs(objects)
    if pairs:
        UsdGeom.Scope.Define(stage, "/World/Joints")
    for a, b in pairs:
        joint = UsdPhysics.FixedJoint.Define(stage, f"/World/Joints/{names[a]}_{names[b]}")
        joint.CreateBody0Rel().SetTargets([f"/World/Objects/{names[a]}"])
        joint.CreateBody1Rel().SetTargets([f"/World/Objects/{names[b]}"])
        relative = np.linalg.inv(poses[a]) @ poses[b]
        joint.CreateLocalPos0Attr(Gf.Vec3f(*relative[:3, 3].tolist()))
        joint.CreateLocalRot0Attr(Gf.Quatf(Gf.Matrix4d(relative.T.tolist()).ExtractRotationQuat()))
        joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        joint.CreateLocalRot1Attr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))


def write_usd(scene_dir: str | os.PathLike, stage_path: str | os.PathLike) -> Path:
    """Write the scene folder ``scene_dir`` as the USD stage ``stage_path`` (.usdc, .usda, .usd or .usdz).

    Writes plainly: ``stage_path`` and, unless it is a ``.usdz`` (which packs them), ``textures/``
    beside it; the caller owns atomicity. Returns ``stage_path``.
    """
    if _PXR_MISSING is not None:
        raise Fire3DError(f"USD export needs usd-core ({_PXR_MISSING}): run scripts/setup.sh to install "
                          "requirements/backend.txt.", code="missing_dependency")
    scene_dir, stage_path = Path(scene_dir), Path(stage_path)
    if stage_path.suffix not in STAGE_SUFFIXES:
        raise Fire3DError(f"{stage_path}: a USD stage's name ends in {', '.join(STAGE_SUFFIXES)}; "
                          "e.g. -o scene.usdc, or scene.usdz for one packed file.", code="bad_output")
    if stage_path.suffix != ".usdz":
        _write_stage(scene_dir, stage_path)
        return stage_path
    work = Path(tempfile.mkdtemp(prefix=".usdz-", dir=stage_path.parent))
    try:
        _write_stage(scene_dir, work / "scene.usdc")
        # the package's first file is the stage; the textures it names follow, by their relative paths
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(work / "scene.usdc")), str(stage_path)):
            raise Fire3DError(f"usd-core could not package {stage_path}: see the messages above.",
                              code="internal")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return stage_path
