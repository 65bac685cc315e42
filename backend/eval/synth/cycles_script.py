"""Render a synthetic scene with Blender Cycles. Runs inside the Blender environment (bpy only).

Usage: python cycles_script.py SCENE_DIR — reads SCENE_DIR/scene.json and SCENE_DIR/meshes.npz
written by render_cycles.py and writes SCENE_DIR/rgb/000000.png ... (8-bit sRGB, Standard view).
Imports only bpy (with its mathutils), numpy and the standard library: this file never sees the backend.
"""

import json
import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def oidn_available() -> bool:
    """Whether this Blender build has OpenImageDenoise (PyPI bpy wheels usually do)."""
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))


def socket(sockets, identifier):
    return next(s for s in sockets if s.identifier == identifier)


def make_material(spec):
    """Principled BSDF whose base colour follows the same solid pattern as the raycast renderer."""
    mat = bpy.data.materials.new(spec["name"])
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    bsdf.inputs["Roughness"].default_value = spec["roughness"]
    bsdf.inputs["Metallic"].default_value = spec["metallic"]
    base = [*srgb_to_linear(spec["base_color"]), 1.0]
    if spec["pattern"] == "flat":
        bsdf.inputs["Base Color"].default_value = base
        return mat
    coord = nodes.new("ShaderNodeTexCoord")
    scaled = nodes.new("ShaderNodeVectorMath")
    scaled.operation = "DIVIDE"
    scaled.inputs[1].default_value = (spec["scale"],) * 3
    links.new(coord.outputs["Object"], scaled.inputs[0])
    cells = nodes.new("ShaderNodeVectorMath")
    cells.operation = "FLOOR"
    links.new(scaled.outputs["Vector"], cells.inputs[0])
    if spec["pattern"] == "noise":
        noise = nodes.new("ShaderNodeTexWhiteNoise")
        noise.noise_dimensions = "3D"
        links.new(cells.outputs["Vector"], noise.inputs["Vector"])
        weight = noise.outputs["Value"]
    else:
        split = nodes.new("ShaderNodeSeparateXYZ")
        links.new(cells.outputs["Vector"], split.inputs[0])
        if spec["pattern"] == "stripes":
            total = split.outputs["X"]
        else:
            add_xy = nodes.new("ShaderNodeMath")
            add_xy.operation = "ADD"
            links.new(split.outputs["X"], add_xy.inputs[0])
            links.new(split.outputs["Y"], add_xy.inputs[1])
            add_z = nodes.new("ShaderNodeMath")
            add_z.operation = "ADD"
            links.new(add_xy.outputs[0], add_z.inputs[0])
            links.new(split.outputs["Z"], add_z.inputs[1])
            total = add_z.outputs[0]
        parity = nodes.new("ShaderNodeMath")
        parity.operation = "FLOORED_MODULO"
        parity.inputs[1].default_value = 2.0
        links.new(total, parity.inputs[0])
        weight = parity.outputs[0]
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    links.new(weight, socket(mix.inputs, "Factor_Float"))
    socket(mix.inputs, "A_Color").default_value = base
    socket(mix.inputs, "B_Color").default_value = [*srgb_to_linear(spec["second_color"]), 1.0]
    links.new(socket(mix.outputs, "Result_Color"), bsdf.inputs["Base Color"])
    return mat


def add_mesh(name, vertices, faces, matrix, material):
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    obj.matrix_world = Matrix([list(row) for row in matrix])
    bpy.context.scene.collection.objects.link(obj)
    return obj


def main(scene_dir: Path) -> None:
    spec = json.loads((scene_dir / "scene.json").read_text())
    arrays = np.load(scene_dir / "meshes.npz")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = spec["samples"]
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = spec["denoise"] and oidn_available()
    if scene.cycles.use_denoising:
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
    scene.cycles.max_bounces = 4
    scene.render.threads_mode = "FIXED"
    scene.render.threads = spec["threads"]
    scene.render.resolution_x, scene.render.resolution_y = spec["width"], spec["height"]
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.exposure = spec["exposure"]

    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.3
    scene.world = world

    for i, m in enumerate(spec["meshes"]):
        add_mesh(m["name"], arrays[f"v{i}"], arrays[f"f{i}"], m["matrix"], make_material(m["material"]))

    light_data = bpy.data.lights.new("light", type="POINT")
    light_data.energy = spec["light_power_w"]
    light_data.shadow_soft_size = 0.3
    light = bpy.data.objects.new("light", light_data)
    light.location = spec["light"]
    scene.collection.objects.link(light)

    cam_data = bpy.data.cameras.new("camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = 36.0
    K = np.asarray(spec["K"])
    w, h = spec["width"], spec["height"]
    cam_data.lens = K[0, 0] * 36.0 / w
    cam_data.shift_x = -(K[0, 2] - (w - 1) / 2) / w
    cam_data.shift_y = (K[1, 2] - (h - 1) / 2) / w
    cam_data.clip_start = 0.05
    cam_data.clip_end = 50.0
    camera = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(camera)
    scene.camera = camera

    out = scene_dir / "rgb"
    out.mkdir(exist_ok=True)
    for i, T in enumerate(spec["T_world_cam"]):
        T = np.asarray(T)
        T_bl = T.copy()
        T_bl[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenCV → Blender camera axes
        camera.matrix_world = Matrix(T_bl.tolist())
        scene.render.filepath = str(out / f"{i:06d}.png")
        bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
