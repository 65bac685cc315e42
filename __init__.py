"""FIRE3D for Blender: feed-forward reconstruction of a captured room into a simulation-ready scene.

The repository root is the Blender extension. Nothing is imported at module level so that
pytest (and any plain Python) can import this file without ``bpy``.
"""


def register():
    from .fire3d_blender import registration

    registration.register()


def unregister():
    from .fire3d_blender import registration

    registration.unregister()
