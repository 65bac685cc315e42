"""Rigid-body settings from scene.json ``physics`` (DESIGN.md).

Objects are ACTIVE with their mass, friction and restitution; the collision shape is a
convex hull, a box, the mesh itself, or a COMPOUND of convex pieces (``collision_parts``,
child objects). The background is PASSIVE with a MESH shape. A small explicit collision
margin keeps resting contacts where the geometry is: Blender's default 4 cm margin on a
mesh shape would lift every object off the floor.
"""

import bpy
import numpy as np

from .scene_format import Physics

COLLISION_MARGIN_M = 0.001
# Blender centres primitive shapes on the object origin, but ours sits at the bottom of the
# object: a "box" is therefore a compound parent with one box-shaped child at the box centre.
_SHAPES = {"convex_hull": "CONVEX_HULL", "mesh": "MESH", "box": "COMPOUND", "convex_decomposition": "COMPOUND"}


def ensure_rigidbody_world(scene: bpy.types.Scene) -> bool:
    """Make sure ``scene`` simulates rigid bodies; True when this call created the world."""
    if scene.rigidbody_world is not None:
        return False
    with bpy.context.temp_override(scene=scene):
        bpy.ops.rigidbody.world_add()
    world = scene.rigidbody_world
    world.point_cache.frame_start = scene.frame_start
    world.point_cache.frame_end = max(scene.frame_end, world.point_cache.frame_end)
    return True


def add_rigid_body(obj: bpy.types.Object, body_type: str, shape: str, physics: Physics | None = None,
                   scene: bpy.types.Scene | None = None) -> None:
    """Make ``obj`` a rigid body of ``scene``'s world (created if missing) by linking it into the world's collection.

    Linking creates the rigid body at once; ``bpy.ops.rigidbody.object_add`` would do the same but
    re-evaluates the view layer around every call, which made importing n objects O(n²).
    """
    scene = scene or bpy.context.scene
    ensure_rigidbody_world(scene)
    world = scene.rigidbody_world
    if world.collection is None:
        world.collection = bpy.data.collections.new("RigidBodyWorld")
    world.collection.objects.link(obj)
    body = obj.rigid_body
    body.type = body_type
    body.collision_shape = shape
    body.use_margin = True
    body.collision_margin = COLLISION_MARGIN_M
    if physics is not None:
        body.mass = max(physics.mass_kg, 1e-3)
        body.friction = physics.friction
        body.restitution = physics.restitution


def apply_physics(obj: bpy.types.Object, physics: Physics, collision_parts: list[bpy.types.Object],
                  scene: bpy.types.Scene | None = None) -> None:
    """Rigid body for an imported object; ``collision_parts`` are its convex pieces (children)."""
    shape = _SHAPES[physics.collision]
    if not physics.dynamic:
        add_rigid_body(obj, "PASSIVE", "MESH" if shape == "COMPOUND" else shape, physics, scene)
        return
    add_rigid_body(obj, "ACTIVE", shape, physics, scene)
    for part in collision_parts:
        add_rigid_body(part, "ACTIVE", "BOX" if physics.collision == "box" else "CONVEX_HULL", scene=scene)


def glue(a: bpy.types.Object, b: bpy.types.Object, collection: bpy.types.Collection, created: list,
         scene: bpy.types.Scene | None = None) -> bpy.types.Object:
    """Hold two rigid bodies together with a FIXED constraint that also stops them colliding with
    each other (scene.json ``glued_to``): an empty in ``collection``, linked into the rigid-body
    world's constraint collection (created if missing); what it creates is appended to ``created``."""
    scene = scene or bpy.context.scene
    world = scene.rigidbody_world
    if world.constraints is None:
        world.constraints = bpy.data.collections.new("RigidBodyConstraints")
        created.append(world.constraints)
    empty = bpy.data.objects.new(f"{a.name} + {b.name} glue", None)
    created.append(empty)
    collection.objects.link(empty)
    empty.matrix_world = a.matrix_world
    empty.empty_display_size = 0.05
    world.constraints.objects.link(empty)  # linking creates the constraint, as for rigid bodies
    constraint = empty.rigid_body_constraint
    constraint.type = "FIXED"
    constraint.object1, constraint.object2 = a, b
    constraint.disable_collisions = True
    return empty


def box_collision_mesh(name: str, obj: bpy.types.Object) -> tuple[bpy.types.Mesh, np.ndarray]:
    """A box spanning ``obj``'s object-frame bounds, centred on its origin, and where that centre is."""
    corners = np.array([corner[:] for corner in obj.bound_box])
    low, high = corners.min(axis=0), corners.max(axis=0)
    half = (high - low) / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata((signs * half).tolist(), [], [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1],
                                                   [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    mesh.update()
    return mesh, (low + high) / 2


def _world_corners(obj: bpy.types.Object) -> np.ndarray:
    matrix = np.array(obj.matrix_world)
    return np.array(obj.bound_box) @ matrix[:3, :3].T + matrix[:3, 3]


def rest_check(scene: bpy.types.Scene, objects: list[bpy.types.Object], frames: int = 120) -> dict[str, float]:
    """How far each object travels over the first ``frames`` frames of ``scene``'s rigid-body simulation.

    Per object name, the largest distance any corner of its bounding box moved (metres), so a chair
    tipping over about its base counts, not only one whose origin slides. A simulation-ready scene
    keeps nearly all of them under 2 cm. Afterwards the scene is back at the frame it was on and the
    cache has its old range: nothing the user set stays changed.
    """
    cache = scene.rigidbody_world.point_cache
    frame_before, end_before, first = scene.frame_current, cache.frame_end, cache.frame_start
    cache.frame_end = max(cache.frame_end, first + frames)
    try:
        scene.frame_set(first)
        start = {obj.name: _world_corners(obj) for obj in objects}
        for frame in range(first + 1, first + frames + 1):  # the solver only steps frame by frame
            scene.frame_set(frame)
        return {obj.name: float(np.linalg.norm(_world_corners(obj) - start[obj.name], axis=1).max())
                for obj in objects}
    finally:
        cache.frame_end = end_before
        scene.frame_set(frame_before)
