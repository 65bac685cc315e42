"""Perception engines: what each must do, and the registry the job picks one from by name."""

from typing import Protocol

from backend.capture.types import Capture
from backend.perception.types import Instances
from backend.registry import Registry


class PerceptionEngine(Protocol):
    """Finds the background and the objects of a posed RGB-D capture."""

    def __init__(self, config) -> None:
        """Build from the job's :class:`backend.config.ReconstructConfig` (load weights here)."""

    def perceive(self, capture: Capture, job) -> Instances:
        """Instances of ``capture``; calls ``job.report("perception", fraction, message)`` between steps."""


ENGINES = Registry("perception", {
    "geometric": "backend.perception.pipeline:GeometricPerception",
    "ground_truth": "backend.perception.ground_truth:GroundTruthPerception",
    "learned": "backend.learned.engines:LearnedPerception",
})
