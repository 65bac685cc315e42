"""The whole job: capture in, scene folder out.

``reconstruct_scene`` runs the stages in order (capture → perception → reconstruction →
meshing, UV, baking → export), reports progress, checks for cancellation between stages, and
writes the scene folder atomically: a failed or cancelled job leaves nothing at ``output``.
The CLI (``python -m backend reconstruct``) and the Blender server both call it.
"""

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.errors import Cancelled, Fire3DError

Progress = Callable[[str, float, str], None]

STAGE_SHARE = {"capture": (0.0, 0.1), "perception": (0.1, 0.25), "reconstruction": (0.25, 0.5),
               "meshing": (0.5, 0.6), "uv": (0.6, 0.65), "baking": (0.65, 0.9), "export": (0.9, 1.0)}
"""Where each stage's own 0–1 progress falls in the job's overall fraction."""


@dataclass
class ReconstructOptions:
    """Options of one reconstruction job (the protocol's ``options`` object, the CLI's flags)."""

    engine: str = "auto"
    """``auto`` (learned when a checkpoint is configured, else geometric), ``geometric`` or ``learned``."""
    checkpoint: str | None = None
    """Folder of the learned engine's checkpoint (config JSON + safetensors)."""
    gt_perception: bool = False
    """Use the benchmark capture's ground-truth instances instead of perception."""
    texture_size: int = 1024
    """Object atlas edge in texels: 512, 1024 or 2048."""
    max_faces: int = 5000
    """Face budget per object."""
    resolution: int = 64
    """Voxel samples along each object's longest side."""
    device: str = "auto"
    """``auto``, ``cpu`` or ``cuda`` for the native kernels."""
    max_frames: int | None = 60
    """Frames used from the capture (spread evenly); None for all."""
    stride: int = 1
    """Keep every n-th frame before ``max_frames``."""
    resize: int | None = None
    """Resample frames to this width before anything else."""
    uv_method: str = "box"
    """``box`` (fast axis-projected charts) or ``xatlas``."""
    settle: bool = True
    """Rest every object on its support and separate interpenetrations before writing."""
    scene_glb: bool = True
    """Also write the assembled scene.glb."""

    @classmethod
    def from_dict(cls, d: dict | None) -> "ReconstructOptions":
        d = dict(d or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise Fire3DError(f"unknown reconstruction option(s) {', '.join(unknown)}; "
                              f"known: {', '.join(sorted(known))}.")
        opts = cls(**d)
        if opts.texture_size not in (512, 1024, 2048):
            raise Fire3DError(f"texture size {opts.texture_size} is not supported: use 512, 1024 or 2048.")
        if opts.max_faces < 100:
            raise Fire3DError(f"a face budget of {opts.max_faces} is too small: use at least 100.")
        if opts.engine not in ("auto", "geometric", "learned"):
            raise Fire3DError(f"unknown engine {opts.engine!r}: use auto, geometric or learned.")
        return opts


def resolve_engine(options: ReconstructOptions) -> str:
    if options.engine == "learned" or (options.engine == "auto" and options.checkpoint):
        raise Fire3DError(
            "the learned FIRE3D engine is not available in this build (no trained checkpoint loader yet); "
            "use --engine geometric." if options.checkpoint else
            "the learned engine needs a checkpoint folder (config JSON + safetensors); none is configured. "
            "Set one with --checkpoint or use --engine geometric.", code="no_checkpoint")
    return "geometric"


def reconstruct_scene(input_path: str | Path, output_dir: str | Path, options: dict | ReconstructOptions | None = None,
                      progress: Progress | None = None, on_object: Callable[[dict], None] | None = None,
                      cancelled: Callable[[], bool] | None = None, atomic: bool = True) -> Path:
    """Reconstruct ``input_path`` into the scene folder ``output_dir``; return its scene.json path.

    ``atomic=False`` writes straight into ``output_dir`` (empty or absent), for a caller that
    already works in a temporary folder it renames itself (the server).
    """
    from backend.capture import read_capture
    from backend.capture.types import CaptureOptions

    opts = options if isinstance(options, ReconstructOptions) else ReconstructOptions.from_dict(options)
    engine = resolve_engine(opts)
    timings: dict[str, float] = {}

    def report(stage: str, fraction: float, message: str = "") -> None:
        if cancelled is not None and cancelled():
            raise Cancelled()
        if progress is not None:
            lo, hi = STAGE_SHARE.get(stage, (0.0, 1.0))
            progress(stage, lo + (hi - lo) * min(max(fraction, 0.0), 1.0), message)

    start = time.perf_counter()
    report("capture", 0.0, f"reading {input_path}")
    capture = read_capture(input_path, CaptureOptions(max_frames=opts.max_frames, stride=opts.stride,
                                                      resize=opts.resize))
    if not capture.has_depth or not capture.has_poses:
        raise Fire3DError(f"{input_path} has no depth or camera poses; reconstruction needs an RGB-D capture "
                          "with poses (RGB-only pose and depth estimation is not available yet).",
                          code="bad_input")
    timings["capture"] = time.perf_counter() - start

    t = time.perf_counter()
    report("perception", 0.0, f"{len(capture.frames)} frames")
    instances = _perceive(capture, opts, input_path)
    timings["perception"] = time.perf_counter() - t
    report("perception", 1.0, f"{len(instances.objects)} objects")

    from backend.meshing.assets import MeshingConfig, build_assets
    from backend.reconstruction.geometric import GeometricConfig, reconstruct_objects
    from backend.reconstruction.room import estimate_room

    t = time.perf_counter()
    object_fields = reconstruct_objects(capture, instances, GeometricConfig(resolution=opts.resolution),
                                        progress=report)
    room = estimate_room(instances, np.stack([f.T_world_cam[:3, 3] for f in capture.frames]))
    timings["reconstruction"] = time.perf_counter() - t
    report("reconstruction", 1.0, f"{len(object_fields)} objects completed")

    bg = instances.background
    room_colour = (np.asarray(instances.colors)[bg.point_indices].mean(axis=0) if bg is not None
                   and len(bg.point_indices) else np.full(3, 0.6))
    room_attrs = np.tile(np.r_[room_colour, 0.8, 0.0].astype(np.float32), (len(room.vertices), 1))
    report("meshing", 0.0, f"meshing {len(object_fields)} objects")
    assets, stage_times = build_assets(
        capture, object_fields, room,
        MeshingConfig(max_faces=opts.max_faces, texture_size=opts.texture_size, uv_method=opts.uv_method,
                      device=opts.device),
        room_attributes=room_attrs, progress=report)
    timings.update(stage_times)
    report("export", 0.0, f"writing {len(assets)} objects")

    from backend.export.scene_writer import write_scene

    timings["total"] = time.perf_counter() - start
    capture_info = {"path": str(Path(input_path).absolute()), "frames": len(capture.frames),
                    "leveling_rotation": capture.leveling_rotation,
                    "leveling_translation": capture.leveling_translation}

    def streamed(entry: dict) -> None:
        report("export", 0.5, entry.get("name", ""))
        if on_object is not None:
            on_object(entry)

    scene_json = write_scene(assets, output_dir, engine=engine, capture_info=capture_info, timings=timings,
                             settle=opts.settle, write_scene_glb=opts.scene_glb, on_object=streamed, atomic=atomic)
    if progress is not None:
        progress("export", 1.0, "done")
    return scene_json


def _perceive(capture, opts: ReconstructOptions, input_path):
    from backend.perception import PerceptionConfig
    from backend.perception.pipeline import fuse, perceive

    if not opts.gt_perception:
        return perceive(capture, PerceptionConfig())
    from backend.eval.gt import load_ground_truth
    from backend.eval.gt_perception import instances_from_ground_truth

    if capture.gt_dir is None:
        raise Fire3DError(f"{input_path} has no gt/ folder: --gt-perception needs a benchmark capture "
                          "(python -m backend.eval.synth ...).")
    gt = load_ground_truth(Path(capture.gt_dir).parent)
    return instances_from_ground_truth(capture, fuse(capture, PerceptionConfig()), gt)
