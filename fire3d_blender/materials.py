"""Principled BSDF materials from glTF PBR materials (base colour sRGB, metallic/roughness Non-Color).

Images are packed into the .blend from the GLB's encoded bytes, so a saved scene is
self-contained and does not depend on the job folder; Blender decodes them lazily.
"""

import bpy

from .glb import Material, Texture


def packed_image(texture: Texture, name: str, colorspace: str) -> bpy.types.Image:
    image = bpy.data.images.new(name, 8, 8)  # the real size comes from the packed file
    image.pack(data=texture.data, data_len=len(texture.data))
    image.source = "FILE"
    image.colorspace_settings.name = colorspace
    return image


def build_material(source: Material, name: str, created: list) -> bpy.types.Material:
    """A node material equivalent to ``source``; every new datablock is appended to ``created``."""
    material = bpy.data.materials.new(name)
    created.append(material)
    if material.node_tree is None:  # Blender < 5.0 creates materials without nodes
        material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = next(node for node in nodes if node.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = source.base_color_factor
    bsdf.inputs["Metallic"].default_value = source.metallic_factor
    bsdf.inputs["Roughness"].default_value = source.roughness_factor
    material.diffuse_color = source.base_color_factor  # solid-mode viewport colour

    if source.base_color_texture is not None:
        image = packed_image(source.base_color_texture, f"{name}_base_color", "sRGB")
        created.append(image)
        tex = nodes.new("ShaderNodeTexImage")
        tex.image, tex.label, tex.location = image, "Base Color", (-600, 300)
        color = tex.outputs["Color"]
        if tuple(source.base_color_factor) != (1.0, 1.0, 1.0, 1.0):
            mix = nodes.new("ShaderNodeMix")
            mix.data_type, mix.blend_type, mix.location = "RGBA", "MULTIPLY", (-300, 300)
            mix.inputs["Factor"].default_value = 1.0
            links.new(color, mix.inputs["A"])
            mix.inputs["B"].default_value = source.base_color_factor
            color = mix.outputs["Result"]
        links.new(color, bsdf.inputs["Base Color"])

    if source.metallic_roughness_texture is not None:
        image = packed_image(source.metallic_roughness_texture, f"{name}_metallic_roughness", "Non-Color")
        created.append(image)
        tex = nodes.new("ShaderNodeTexImage")
        tex.image, tex.label, tex.location = image, "Metallic Roughness", (-800, -100)
        split = nodes.new("ShaderNodeSeparateColor")
        split.mode, split.location = "RGB", (-500, -100)
        links.new(tex.outputs["Color"], split.inputs["Color"])
        for channel, socket, factor in (("Green", "Roughness", source.roughness_factor),
                                        ("Blue", "Metallic", source.metallic_factor)):
            value = split.outputs[channel]
            if factor != 1.0:
                scale = nodes.new("ShaderNodeMath")
                scale.operation, scale.location = "MULTIPLY", (-300, -100 if socket == "Roughness" else -250)
                scale.inputs[1].default_value = factor
                links.new(value, scale.inputs[0])
                value = scale.outputs["Value"]
            links.new(value, bsdf.inputs[socket])
    return material
