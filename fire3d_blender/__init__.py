"""Blender-side library of the FIRE3D extension.

bpy-free (importable and tested in any Python): ``protocol``, ``scene_format``, ``glb``,
``backend_client``. Everything else builds Blender data and imports ``bpy``. Imports within
the extension are relative, so it works under any package name (``bl_ext.<repo>.fire3d``
when installed, the repository folder's name, or a test alias).
"""
