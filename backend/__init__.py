"""FIRE3D backend: capture → perception → reconstruction → meshing → export.

Runs out of process (``python -m backend ...`` or ``python -m backend.server``); never
imported by Blender and never imports ``bpy``.
"""
