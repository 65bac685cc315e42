"""Synthetic benchmark captures with exact ground truth (capture v1 folder + ``gt/``, DESIGN.md).

``generate_scene(tier, seed, out_dir)`` lays out a procedural room (scene.py), walks a camera
through it (cameras.py), renders exact depth and instance ids by raycasting (render_raycast.py)
and colour by raycasting or Blender Cycles (render_cycles.py), adds sensor noise on the noisy
tier (noise.py), and writes everything atomically (:func:`backend.output.output_folder`).

Tiers: ``sparse`` (few objects, far apart), ``cluttered`` (touching, stacked, items on tables and
desks, seats pushed against them), ``noisy`` (Kinect-like depth noise and pose jitter), ``scan`` (the room
as a fused RGB-D scan renders it: scan_like.py) and ``one_sided`` (a casual sweep or walk-through
instead of a loop). Designs and seeds are split into dev and test (designs.py).
"""

from pathlib import Path

import numpy as np

GENERATOR_VERSION = 2
"""Bumped whenever the same (tier, seed) starts giving another room (2: chairs pushed in and small objects
under tables, desks and benches); cached benchmark rooms carry it in their folder name and ground truth,
so rooms of an older generator are never scored as if they were this one's."""
TIER_NAMES = ("sparse", "cluttered", "noisy", "scan", "one_sided")
RENDERERS = ("raycast", "cycles")
POSE_NOISE_TRANSLATION_M = 0.005
"""Per-axis standard deviation of the noisy tier's camera position error."""
POSE_NOISE_ROTATION_DEG = 0.45
"""Standard deviation of the noisy tier's camera rotation error (about a random axis)."""


MIN_VISIBLE_PIXELS = 10
"""An object counts as seen in a frame showing at least this many of its pixels."""


def _frames_visible(renders, n_objects: int) -> np.ndarray:
    """Per object, how many frames show it."""
    counts = np.zeros(n_objects, dtype=int)
    for r in renders:
        pixels = np.bincount(r.instances.ravel(), minlength=n_objects + 2)[2:n_objects + 2]
        counts += pixels >= MIN_VISIBLE_PIXELS
    return counts


def _texture_everything(scene) -> None:
    """Replace every material's pattern by fine blocky noise of its own colour, darkened (in place)."""
    from dataclasses import replace

    def fine(material, period: float):
        dark = tuple(float(c * 0.55) for c in material.base_color)
        return replace(material, pattern="noise", second_color=dark, scale=period)

    scene.room.materials = {name: fine(m, 0.06) for name, m in scene.room.materials.items()}
    for obj in scene.objects:
        obj.material = fine(obj.material, 0.02)


def generate_scene(tier: str, seed: int, out_dir, width: int = 320, height: int = 240, n_frames: int = 60,
                   renderer: str = "raycast", n_objects: int | None = None, cycles_samples: int = 16,
                   textured: bool = False, split: str | None = None) -> Path:
    """Write one benchmark capture with ground truth to ``out_dir`` and return its path.

    ``n_objects`` None draws 6–16 objects; otherwise exactly that many are placed. ``textured``
    gives every surface a fine random texture (what RGB-only pose and depth estimation needs;
    the benchmark of that compares it with the tier's own, partly plain, surfaces). ``split``
    (``dev``/``test``) picks the designs; None takes the split ``seed`` belongs to (dev seeds
    0–999, test 1000–1999: designs.SPLITS). The same arguments always give byte-identical output.
    """
    import trimesh

    from backend.capture.ground_truth import write_ground_truth
    from backend.capture.types import Capture, Frame
    from backend.capture.writer import write_capture
    from backend.errors import Fire3DError
    from backend.eval.synth.cameras import intrinsics, one_sided_path, perturb_pose, walk_path
    from backend.eval.synth.designs import SPLITS, split_of_seed
    from backend.eval.synth.noise import noisy_depth
    from backend.eval.synth.render_raycast import BACKGROUND_VALUE, RaycastRenderer
    from backend.eval.synth.scene import build_scene
    from backend.output import output_folder

    if tier not in TIER_NAMES:
        raise Fire3DError(f"unknown tier {tier!r}: choose one of {', '.join(TIER_NAMES)}.")
    if renderer not in RENDERERS:
        raise Fire3DError(f"unknown renderer {renderer!r}: choose one of {', '.join(RENDERERS)}.")
    if n_frames < 1 or width < 8 or height < 8:
        raise Fire3DError(f"need at least 1 frame of 8×8 pixels (got {n_frames} frames of {width}×{height}).")
    if n_objects is not None and n_objects < 0:
        raise Fire3DError(f"n_objects must be 0 or more (got {n_objects}).")
    split = split or (split_of_seed(seed) if seed >= 0 else "dev")
    if split not in SPLITS:
        raise Fire3DError(f"unknown split {split!r}: choose one of {', '.join(SPLITS)}.")
    out_dir = Path(out_dir)

    scene = build_scene(tier, seed, n_objects, split=split)
    if textured:
        _texture_everything(scene)
    rng = np.random.default_rng([seed, 1000 + TIER_NAMES.index(tier), n_objects or 0])
    K = intrinsics(width, height, float(rng.uniform(60.0, 70.0)))
    caster = RaycastRenderer(scene)
    path_rng_state = rng.bit_generator.state
    poses = one_sided_path(scene, n_frames, rng) if tier == "one_sided" else walk_path(scene, n_frames, rng)
    renders = [caster.render(K, T, width, height) for T in poses]
    seen = _frames_visible(renders, len(scene.objects))
    hidden = tuple(int(k) for k in np.nonzero(seen < min(3, n_frames))[0])
    if hidden and tier != "one_sided":  # walk again, stepping up to what the first walk barely saw
        rng.bit_generator.state = path_rng_state
        poses = walk_path(scene, n_frames, rng, focus=hidden)
        renders = [caster.render(K, T, width, height) for T in poses]
        seen = _frames_visible(renders, len(scene.objects))
    if renderer == "cycles":
        from backend.eval.synth.render_cycles import render_cycles

        colours = render_cycles(scene, K, poses, width, height, samples=cycles_samples)
    else:
        colours = [r.rgb for r in renders]

    noise_rng = np.random.default_rng([seed, 2000 + TIER_NAMES.index(tier), n_objects or 0])
    if tier == "scan":
        noisy_frames = [Frame(rgb=r.rgb, depth=noisy_depth(r.depth, r.normals, K, T, noise_rng), K=K.copy(),
                              T_world_cam=T) for r, T in zip(renders, poses, strict=True)]
        from backend.eval.synth.scan_like import rescan

        renders = rescan(caster, noisy_frames, noise_rng)
        colours = [r.rgb for r in renders] if renderer == "raycast" else colours
        seen = _frames_visible(renders, len(scene.objects))
    frames = []
    for i, (render, rgb, T) in enumerate(zip(renders, colours, poses)):
        depth, T_written = render.depth, T
        if tier == "noisy":
            depth = noisy_depth(render.depth, render.normals, K, T, noise_rng)
            T_written = perturb_pose(T, noise_rng, POSE_NOISE_TRANSLATION_M, POSE_NOISE_ROTATION_DEG)
        frames.append(Frame(rgb=rgb, depth=depth, K=K.copy(), T_world_cam=T_written, name=f"synthetic frame {i}"))

    objects, meshes = [], {}
    for k, obj in enumerate(scene.objects):
        rel = f"gt/meshes/{obj.id}.ply"
        meshes[rel] = obj.world_mesh()
        support_z = (0.0 if obj.support == "floor" else obj.support_z if obj.support_z is not None
                     else next(o.top_z for o in scene.objects if o.id == obj.support))
        objects.append({"id": obj.id, "instance_value": k + 2, "category": obj.category, "obb": obj.obb.to_json(),
                        "mesh": rel, "material": obj.material.to_json(), "support": obj.support,
                        "support_z": support_z, "source": obj.source, "watertight": bool(meshes[rel].is_watertight),
                        "frames_visible": int(seen[k]), "tucked_under": obj.tucked_under})
    background = trimesh.util.concatenate(list(scene.room.structure().values()))
    meshes["gt/background.ply"] = background
    extra = {"tier": tier, "seed": seed, "split": split, "renderer": renderer, "generator_version": GENERATOR_VERSION,
             "room": {"size": list(scene.room.size), "height": scene.room.height,
                      "has_ceiling": scene.room.has_ceiling,
                      "materials": {n: m.to_json() for n, m in scene.room.materials.items()}},
             "light": scene.light.tolist(),
             "background": {"instance_value": BACKGROUND_VALUE, "mesh": "gt/background.ply"},
             "cameras": [T.tolist() for T in poses]}

    # A benchmark capture replaces an earlier one at out_dir (never a folder of anything else).
    with output_folder(out_dir, "capture", overwrite=True) as folder:
        write_ground_truth(folder / "gt", objects, meshes, [r.instances for r in renders], extra)
        capture = Capture(frames=frames, up=np.array([0.0, 0.0, 1.0]), depth_scale=1000.0,
                          source=f"synthetic:{tier}:{seed}", source_format="fire3d-synth")
        write_capture(capture, folder)
    return out_dir

