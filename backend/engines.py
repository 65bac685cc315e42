"""Which engine runs each stage of a job, and why (recorded in scene.json)."""

from dataclasses import dataclass

from backend.errors import Fire3DError


@dataclass
class EngineChoice:
    perception: str
    reconstruction: str
    reason: str
    """One sentence for scene.json: why these engines ran."""

    @property
    def name(self) -> str:
        """scene.json's ``engine``: the reconstruction engine (it makes the meshes), with the
        perception engine after a ``+`` when it differs."""
        if self.perception in (self.reconstruction, "ground_truth"):
            return self.reconstruction
        return f"{self.reconstruction}+{self.perception}"


def choose_engines(config) -> EngineChoice:
    """Resolve ``auto`` (job level, then per stage) to registered engine names."""
    if config.engine == "auto":
        if config.checkpoint:
            from backend.learned.record import auto_choice

            job_engine, reason = auto_choice(config.checkpoint)
        else:
            job_engine, reason = "geometric", "no learned checkpoint is configured"
    else:
        job_engine, reason = config.engine, f"engine {config.engine} was asked for"
    if job_engine == "learned" and not config.checkpoint:
        from backend.learned.record import missing_checkpoint_message

        raise Fire3DError(missing_checkpoint_message(), code="no_checkpoint")
    perception = job_engine if config.perception.engine == "auto" else config.perception.engine
    reconstruction = job_engine if config.reconstruction.engine == "auto" else config.reconstruction.engine
    if config.perception.engine != "auto":
        reason += f"; perception: {perception} was asked for"
    if config.reconstruction.engine != "auto":
        reason += f"; reconstruction: {reconstruction} was asked for"
    return EngineChoice(perception, reconstruction, reason)
