"""Scene export: the scene folder Blender imports (DESIGN.md, "Scene folder (output), version 1").

``scene_writer.write_scene`` is the entry point; ``gltf`` writes and reads the GLBs,
``manifest`` scene.json, ``physics`` the rigid-body settings, ``settle`` the settle pass.
"""
