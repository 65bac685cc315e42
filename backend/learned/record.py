"""A checkpoint's recorded benchmark (``DIR/benchmark.json``), read without importing torch.

``python -m backend.learned.bench compare --checkpoint DIR --record`` writes it: the learned
engine's figures next to the geometric engine's on the same test-split rooms, and per stage
whether the learned one beats the geometric one. ``--engine auto`` reads it to decide.
"""

import json
from pathlib import Path

from backend.errors import Fire3DError

FILE = "benchmark.json"

SHIPPED_CHECKPOINT = Path(__file__).parent / "checkpoints" / "small-cpu"
"""The checkpoint that comes with the repository (see its MODEL_CARD.md). It is never used unless
asked for: it loses to the geometric engine on the test split, so it is opt-in."""


def missing_checkpoint_message() -> str:
    """What to say when the learned engine is asked for without a checkpoint folder."""
    message = ("the learned engine needs a checkpoint folder (a JSON config and safetensors per network); none is "
               "configured. Set one with --checkpoint (or the Checkpoint Folder preference), or use --engine "
               "geometric.")
    if (SHIPPED_CHECKPOINT / "perception.json").is_file():
        message += (f" The repository ships a small trained one, weaker than the geometric engine (see its "
                    f"MODEL_CARD.md): --checkpoint {SHIPPED_CHECKPOINT}")
    return message


def read_benchmark(folder: str | Path) -> dict | None:
    """The recorded benchmark of checkpoint ``folder``, or None when it has none."""
    path = Path(folder) / FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise Fire3DError(f"{path} is not readable JSON ({exc}); fix it, or delete it so that --engine auto "
                          "uses the geometric engine.", code="bad_checkpoint") from None
    if not isinstance(data, dict) or data.get("format") != "fire3d-benchmark":
        raise Fire3DError(f"{path} is not a fire3d-benchmark file; rewrite it with python -m backend.learned.bench "
                          "compare --record.", code="bad_checkpoint")
    return data


def auto_choice(folder: str) -> tuple[str, str]:
    """(engine, reason) for ``--engine auto`` with checkpoint ``folder``: learned only when its
    recorded benchmark beats the geometric engine in both perception and reconstruction."""
    if not Path(folder).is_dir():
        raise Fire3DError(f"the checkpoint folder {folder} does not exist: point --checkpoint (or the Checkpoint "
                          "Folder preference) at a folder written by python -m backend train, or leave it unset "
                          "for the geometric engine.", code="no_checkpoint")
    record = read_benchmark(folder)
    if record is None:
        return "geometric", (f"the checkpoint {folder} has no recorded benchmark ({FILE}), so auto kept the "
                             "geometric engine; run python -m backend.learned.bench compare --record, or ask for "
                             "--engine learned")
    learned, geometric = record.get("learned", {}), record.get("geometric", {})
    beats = record.get("beats_geometric", {})
    seeds = f"{record.get('tier')} seeds {record.get('seeds')}"
    figures = (f"AP25 {learned.get('AP25', float('nan')):.3f} vs {geometric.get('AP25', float('nan')):.3f}, "
               f"Chamfer {learned.get('chamfer_cm', float('nan')):.2f} vs "
               f"{geometric.get('chamfer_cm', float('nan')):.2f} cm on {seeds}")
    if beats.get("perception") and beats.get("reconstruction"):
        return "learned", f"the checkpoint's recorded benchmark beats the geometric engine ({figures})"
    return "geometric", (f"the checkpoint's recorded benchmark does not beat the geometric engine ({figures}), so "
                         "auto kept the geometric engine; ask for --engine learned to run it anyway")
