"""Perception stage: posed RGB-D capture in, background + object instances (boxes, masks, scores) out."""

from backend.perception.config import PerceptionConfig
from backend.perception.pipeline import perceive
from backend.perception.types import Instance, Instances

__all__ = ["Instance", "Instances", "PerceptionConfig", "perceive"]
