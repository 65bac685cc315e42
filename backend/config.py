"""The one configuration of a reconstruction job (see :mod:`backend.settings` for the machinery).

Every default and every choice list of the backend is written once, in ``ReconstructConfig`` or
one of the stage configs it nests. The command line, the server's ``options``, ``--config`` files,
scene.json's ``config`` block and the Blender preferences (through the generated
``fire3d_blender/config_schema.json``) are all derived from it.
"""

import argparse
from dataclasses import dataclass, field
from typing import Literal

from backend import settings
from backend.capture.types import CaptureConfig
from backend.export.config import ExportConfig, PhysicsConfig
from backend.learned.config import LearnedConfig
from backend.meshing.config import MeshingConfig
from backend.perception.config import PerceptionConfig
from backend.reconstruction.config import ReconstructionConfig


@dataclass
class ReconstructConfig:
    """Everything a reconstruction job can be told."""

    engine: Literal["auto", "geometric", "learned"] = "auto"
    """Engine of perception and reconstruction: learned (the FIRE3D networks; needs a checkpoint),
    geometric (weight-free), or auto (learned only when a checkpoint is configured and its recorded
    benchmark beats the geometric engine). A stage's own engine setting overrides it."""
    checkpoint: str | None = None
    """Folder of the learned engine's checkpoint (a JSON config and safetensors per network)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where native kernels and networks run; auto uses CUDA when a GPU is present."""
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    """Which frames are read, at what size, and which depth is kept."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """How the objects of the room are found."""
    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    """How each object's complete geometry and material are inferred."""
    meshing: MeshingConfig = field(default_factory=MeshingConfig)
    """Meshing, decimation, UV unwrapping and texture baking."""
    export: ExportConfig = field(default_factory=ExportConfig)
    """What the scene folder holds."""
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    """Rigid-body settings written to scene.json."""
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    """The learned engine's network sizes, training and sampling (a checkpoint keeps the sizes it was trained with)."""


ALIASES: dict[str, str] = {
    "format": "capture.format",
    "max-frames": "capture.max_frames",
    "stride": "capture.stride",
    "resize": "capture.resize",
    "depth-min": "capture.depth_min",
    "depth-max": "capture.depth_max",
    "depth-scale": "capture.depth_scale",
    "min-confidence": "capture.min_confidence",
    "level": "capture.level",
    "camera-height": "capture.estimate.camera_height",
    "scale": "capture.estimate.scale",
    "known-distance": "capture.estimate.known_distance",
    "camera-track": "capture.estimate.camera_track",
    "voxel-size": "perception.voxel_size",
    "resolution": "reconstruction.resolution",
    "texture-size": "meshing.texture_size",
    "max-faces": "meshing.max_faces",
    "uv": "meshing.uv_method",
    "settle": "export.settle",
    "scene-glb": "export.scene_glb",
    "usd": "export.usd",
}
"""Short names of the most used settings: ``--max-faces`` stands for ``--meshing.max-faces``, and
``{"max_faces": 20000}`` in ``options`` or a ``--config`` file for ``{"meshing": {"max_faces": 20000}}``."""

SECTIONS = ("capture", "perception", "reconstruction", "meshing", "export", "physics", "learned")


def load_config(overrides: dict | None = None) -> ReconstructConfig:
    """The checked configuration: defaults with ``overrides`` (nested dict, aliases allowed) applied."""
    return settings.from_dict(ReconstructConfig, settings.expand_aliases(overrides or {}, ALIASES))


def add_arguments(parser: argparse.ArgumentParser, sections: tuple[str, ...] = SECTIONS,
                  top_level: bool = True) -> None:
    """Flags for every setting of ``sections`` (and the job-level ones when ``top_level``)."""
    aliases = {a: p for a, p in ALIASES.items() if p.split(".")[0] in sections}
    settings.add_arguments(parser, ReconstructConfig, sections, aliases, top_level)


def from_arguments(args: argparse.Namespace, extra: dict | None = None) -> ReconstructConfig:
    """The checked configuration from parsed flags, ``extra`` (set by the command itself) on top."""
    given = settings.overrides_from_arguments(args, ReconstructConfig, ALIASES)
    return settings.from_dict(ReconstructConfig, settings.merge(given, extra or {}))


def schema() -> dict[str, dict]:
    """Every setting by dotted path with its default, type, choices, range and help."""
    return settings.schema(ReconstructConfig)
