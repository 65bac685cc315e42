"""Does a USD stage's physics hold? Build pybullet from what the stage says alone, and see what moves.

``python -m backend.eval.usd_physics STAGE.usdc [--seconds 2]``

Read with usd-core only (not with the exporter's code): every prim with ``CollisionAPI`` is a
collider of its nearest ``RigidBodyAPI`` ancestor (a dynamic body with ``MassAPI``'s mass), or a
static body of its own. ``convexHull`` colliders become convex meshes (several of them a compound
body), ``none`` a static concave triangle mesh; friction and restitution come from the material
bound for the ``physics`` purpose. Gravity is the ``PhysicsScene``'s. The same figures as
:mod:`backend.eval.physics_check` (which reads scene.json): how far each body's vertices went.
"""

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
import pybullet
import trimesh

from backend.eval.physics_check import TIME_STEP_S, ObjectMotion


def read_bodies(stage_path: str | os.PathLike) -> tuple[np.ndarray, dict[str, dict]]:
    """The stage's gravity vector and, per body prim path: world pose, dynamic, mass, friction,
    restitution and its colliders as (points in the body frame, triangles, approximation)."""
    from pxr import Usd, UsdGeom, UsdPhysics, UsdShade

    stage = Usd.Stage.Open(str(stage_path))
    time = Usd.TimeCode.Default()
    gravity = np.array([0.0, 0.0, -9.81])
    bodies: dict[str, dict] = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdPhysics.Scene):
            scene = UsdPhysics.Scene(prim)
            gravity = np.asarray(scene.GetGravityDirectionAttr().Get()) * scene.GetGravityMagnitudeAttr().Get()
        if not prim.HasAPI(UsdPhysics.CollisionAPI):
            continue
        owner = prim
        while owner.IsValid() and not owner.HasAPI(UsdPhysics.RigidBodyAPI):
            owner = owner.GetParent()
        owner = owner if owner.IsValid() else prim
        world = np.asarray(UsdGeom.Xformable(owner).ComputeLocalToWorldTransform(time)).T
        to_body = np.linalg.inv(world) @ np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)).T
        mesh = UsdGeom.Mesh(prim)
        points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64) @ to_body[:3, :3].T + to_body[:3, 3]
        triangles = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        material = UsdPhysics.MaterialAPI(UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial("physics")[0]
                                          .GetPrim())
        dynamic = owner.HasAPI(UsdPhysics.RigidBodyAPI)
        body = bodies.setdefault(str(owner.GetPath()), {
            "pose": world, "dynamic": dynamic,
            "mass": float(UsdPhysics.MassAPI(owner).GetMassAttr().Get()) if dynamic else 0.0,
            "friction": float(material.GetDynamicFrictionAttr().Get()),
            "restitution": float(material.GetRestitutionAttr().Get()), "colliders": []})
        approximation = UsdPhysics.MeshCollisionAPI(prim).GetApproximationAttr().Get()
        if approximation == "boundingCube":  # the box of the collider's points, as a convex mesh
            box = trimesh.creation.box(bounds=[points.min(axis=0), points.max(axis=0)])
            points, triangles, approximation = np.asarray(box.vertices), np.asarray(box.faces), "convexHull"
        body["colliders"].append((points, triangles, approximation))
    return gravity, bodies


def simulate_usd(stage_path: str | os.PathLike, seconds: float = 2.0) -> dict[str, ObjectMotion]:
    """Simulate the stage for ``seconds``; per dynamic body prim path, how it moved."""
    gravity, bodies = read_bodies(stage_path)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        with tempfile.TemporaryDirectory(prefix="usd-physics-") as tmp:
            pybullet.setGravity(*gravity.tolist(), physicsClientId=client)
            pybullet.setTimeStep(TIME_STEP_S, physicsClientId=client)
            tracked = {}
            for k, (path, body) in enumerate(bodies.items()):
                pieces = body["colliders"]
                if body["dynamic"]:
                    if {a for _, _, a in pieces} != {"convexHull"}:
                        raise ValueError(f"{path}: dynamic colliders other than convex hulls are not simulated here")
                    # the body's frame sits at the centre of mass of its convex pieces
                    hulls = [trimesh.Trimesh(p, t).convex_hull for p, t, _ in pieces]
                    com = trimesh.util.concatenate(hulls).center_mass
                    files = []
                    for j, (points, triangles, _) in enumerate(pieces):  # pybullet takes compound meshes as files
                        files.append(str(Path(tmp, f"{k}_{j}.obj")))
                        trimesh.Trimesh(points - com, triangles, process=False).export(files[-1])
                    shape = pybullet.createCollisionShapeArray([pybullet.GEOM_MESH] * len(files), fileNames=files,
                                                               physicsClientId=client)
                else:
                    com = np.zeros(3)
                    shape = pybullet.createCollisionShape(
                        pybullet.GEOM_MESH, vertices=np.vstack([p for p, _, _ in pieces]).tolist(),
                        indices=np.vstack([t + sum(len(q) for q, _, _ in pieces[:i]) for i, (_, t, _) in
                                           enumerate(pieces)]).ravel().tolist(),
                        flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
                pose = body["pose"]
                position = pose[:3, :3] @ com + pose[:3, 3]
                w, x, y, z = trimesh.transformations.quaternion_from_matrix(pose)
                handle = pybullet.createMultiBody(body["mass"], shape, basePosition=position.tolist(),
                                                  baseOrientation=[x, y, z, w], physicsClientId=client)
                pybullet.changeDynamics(handle, -1, lateralFriction=body["friction"],
                                        restitution=body["restitution"], physicsClientId=client)
                if body["dynamic"]:
                    local = np.vstack([p for p, _, _ in pieces]) - com
                    tracked[path] = (handle, local, local @ pose[:3, :3].T + position)
        for _ in range(int(round(seconds / TIME_STEP_S))):
            pybullet.stepSimulation(physicsClientId=client)
        motions = {}
        for path, (handle, local, start) in tracked.items():
            position, orientation = pybullet.getBasePositionAndOrientation(handle, physicsClientId=client)
            rotation = np.asarray(pybullet.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            end = local @ rotation.T + np.asarray(position)
            motions[path] = ObjectMotion(displacement_m=float(np.linalg.norm(end - start, axis=1).max()),
                                         start_min_z_m=float(start[:, 2].min()), end_min_z_m=float(end[:, 2].min()))
        return motions
    finally:
        pybullet.disconnect(physicsClientId=client)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("stages", nargs="+", help="USD stages (.usdc, .usda, .usdz)")
    p.add_argument("--seconds", type=float, default=2.0)
    args = p.parse_args(argv)
    total = still = 0
    for stage in args.stages:
        motions = simulate_usd(stage, args.seconds)
        moved = np.array([m.displacement_m for m in motions.values()])
        total, still = total + len(moved), still + int((moved < 0.02).sum())
        print(f"{stage}: {int((moved < 0.02).sum())}/{len(moved)} objects moved < 2 cm in {args.seconds:g} s; "
              f"median {100 * np.median(moved):.2f} cm, largest {100 * moved.max():.2f} cm")
    print(f"all: {still}/{total} ({100 * still / max(total, 1):.0f} %) moved < 2 cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
