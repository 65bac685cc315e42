"""Operators of the FIRE3D extension (registered by ``fire3d_blender.registration``)."""

from . import backend, import_scene, reconstruct

modules = (reconstruct, import_scene, backend)


def register():
    for module in modules:
        module.register()


def unregister():
    for module in reversed(modules):
        module.unregister()
