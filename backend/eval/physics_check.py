"""Is an exported scene simulation-ready? Drop it into pybullet and see what moves.

Objects become dynamic convex hulls of their GLB meshes (or compounds of their convex pieces, for
``convex_decomposition``) with scene.json's mass, friction and restitution; the background a
static concave triangle mesh. Gravity −Z, 240 Hz.
"""

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet
import trimesh

from backend.export.manifest import glued_pairs
from backend.export.physics import welded_mesh
from backend.export.scene_writer import load_object_glb, read_scene
from backend.geometry import transform_points

TIME_STEP_S = 1.0 / 240.0


@dataclass
class ObjectMotion:
    """How far one object went during the simulation."""

    displacement_m: float
    """Largest distance any of its vertices travelled (translation and rotation together)."""
    start_min_z_m: float
    """Lowest world z of its mesh at the start."""
    end_min_z_m: float
    """Lowest world z of its mesh at the end."""


def _welded(path: Path) -> trimesh.Trimesh:
    mesh = load_object_glb(path)
    return welded_mesh(mesh.vertices, mesh.faces)


def _compound(client: int, pieces: list[np.ndarray]) -> int:
    """One collision shape of several convex pieces (pybullet takes compound meshes only as files)."""
    with tempfile.TemporaryDirectory(prefix="fire3d-pieces-") as tmp:
        files = []
        for k, vertices in enumerate(pieces):
            files.append(os.path.join(tmp, f"{k}.obj"))
            trimesh.convex.convex_hull(vertices).export(files[-1])
        return pybullet.createCollisionShapeArray([pybullet.GEOM_MESH] * len(files), fileNames=files,
                                                  meshScales=[[1.0, 1.0, 1.0]] * len(files), physicsClientId=client)


def _quaternion_matrix(quaternion_xyzw) -> np.ndarray:
    return np.asarray(pybullet.getMatrixFromQuaternion(quaternion_xyzw)).reshape(3, 3)


def simulate_scene(scene_dir: str | os.PathLike, seconds: float = 2.0) -> dict[str, ObjectMotion]:
    """Simulate the scene folder (or its scene.json) for ``seconds``; per dynamic object id, how it moved."""
    scene_dir = Path(scene_dir)
    if scene_dir.is_file():
        scene_dir = scene_dir.parent
    manifest = read_scene(scene_dir)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        pybullet.setTimeStep(TIME_STEP_S, physicsClientId=client)
        bodies = {}
        for entry in manifest.objects:
            mesh = _welded(scene_dir / entry.mesh)
            if entry.physics.dynamic:
                # the body's frame sits at the centre of mass, so pybullet's inertia is the mesh's
                com = mesh.center_mass if mesh.is_watertight else mesh.convex_hull.center_mass
                if entry.physics.collision_parts:  # convex pieces, as scene.json asks
                    shape = _compound(client, [_welded(scene_dir / part).vertices - com
                                               for part in entry.physics.collision_parts])
                else:
                    shape = pybullet.createCollisionShape(pybullet.GEOM_MESH, vertices=(mesh.vertices - com).tolist(),
                                                          physicsClientId=client)
                position = transform_points(entry.pose, com[None])[0]
                mass = entry.physics.mass_kg
            else:
                com = np.zeros(3)
                shape = pybullet.createCollisionShape(pybullet.GEOM_MESH, vertices=mesh.vertices.tolist(),
                                                      indices=mesh.faces.reshape(-1).tolist(),
                                                      flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH,
                                                      physicsClientId=client)
                position = entry.pose[:3, 3]
                mass = 0.0
            rotation = trimesh.transformations.quaternion_from_matrix(entry.pose)  # w, x, y, z
            body = pybullet.createMultiBody(baseMass=mass, baseCollisionShapeIndex=shape,
                                            basePosition=position.tolist(),
                                            baseOrientation=[*rotation[1:], rotation[0]], physicsClientId=client)
            pybullet.changeDynamics(body, -1, lateralFriction=entry.physics.friction,
                                    restitution=entry.physics.restitution, physicsClientId=client)
            if entry.physics.dynamic:
                bodies[entry.id] = (body, mesh.vertices - com, transform_points(entry.pose, mesh.vertices))
        for id_a, id_b in glued_pairs(manifest.objects):  # one fixed joint each, and no collisions between them
            if id_a in bodies and id_b in bodies:
                a, b = bodies[id_a][0], bodies[id_b][0]
                pybullet.setCollisionFilterPair(a, b, -1, -1, 0, physicsClientId=client)
                # the joint holds b where it is now in a's frame
                pos_a, orn_a = pybullet.getBasePositionAndOrientation(a, physicsClientId=client)
                pos_b, orn_b = pybullet.getBasePositionAndOrientation(b, physicsClientId=client)
                inv_pos, inv_orn = pybullet.invertTransform(pos_a, orn_a)
                rel_pos, rel_orn = pybullet.multiplyTransforms(inv_pos, inv_orn, pos_b, orn_b)
                joint = pybullet.createConstraint(a, -1, b, -1, pybullet.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
                                                  parentFrameOrientation=rel_orn, physicsClientId=client)
                pybullet.changeConstraint(joint, maxForce=1e6, physicsClientId=client)
        for _ in range(int(round(seconds / TIME_STEP_S))):
            pybullet.stepSimulation(physicsClientId=client)
        motions = {}
        for object_id, (body, local_vertices, start_vertices) in bodies.items():
            position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
            end_vertices = local_vertices @ _quaternion_matrix(orientation).T + np.asarray(position)
            motions[object_id] = ObjectMotion(
                displacement_m=float(np.linalg.norm(end_vertices - start_vertices, axis=1).max()),
                start_min_z_m=float(start_vertices[:, 2].min()), end_min_z_m=float(end_vertices[:, 2].min()))
        return motions
    finally:
        pybullet.disconnect(physicsClientId=client)
