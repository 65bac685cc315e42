"""Reconstruction engines: what each must do, and the registry the job picks one from by name."""

from typing import Protocol

from backend.capture.types import Capture
from backend.perception.types import Instances
from backend.reconstruction.types import ObjectFields
from backend.registry import Registry


class ReconstructionEngine(Protocol):
    """Infers every object's complete geometry and material, all objects in one packed batch."""

    def __init__(self, config) -> None:
        """Build from the job's :class:`backend.config.ReconstructConfig` (load weights here)."""

    def reconstruct(self, capture: Capture, instances: Instances, job) -> ObjectFields:
        """Fields of every object instance (background excluded), in their object frames."""


ENGINES = Registry("reconstruction", {
    "geometric": "backend.reconstruction.geometric:GeometricReconstruction",
    "learned": "backend.learned.engines:LearnedReconstruction",
})
