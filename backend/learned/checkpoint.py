"""A checkpoint folder: per network ``<name>.json`` (class and sizes) + ``<name>.safetensors``.

```
DIR/perception.json   {"format": "fire3d-network", "version": 1, "class": "PerceptionNet", "config": {...}}
DIR/perception.safetensors
DIR/vae.json, vae.safetensors, flow.json, flow.safetensors
DIR/benchmark.json    (optional) the checkpoint's recorded figures next to the geometric engine's
DIR/model_card.md     (optional) data, steps, figures
```

Loading is strict: a missing file, a class or format this code does not know, or weights that do
not fit the recorded sizes (missing, unexpected or misshapen tensors) is a :class:`Fire3DError`
naming the file. Nothing is ever downloaded.
"""

import json
from pathlib import Path

import torch
from torch import nn

from backend.errors import Fire3DError
from backend.learned.config import FlowConfig, PerceptionNetConfig, VAEConfig
from backend.settings import from_dict, to_dict

FORMAT, VERSION = "fire3d-network", 1


def _build(cls_name: str, spec: dict, where: Path) -> nn.Module:
    from backend.learned.flow import CascadedFlow
    from backend.learned.latent import FieldVAE
    from backend.learned.perception_net import PerceptionNet

    try:
        if cls_name == "PerceptionNet":
            return PerceptionNet(from_dict(PerceptionNetConfig, spec["config"]))
        if cls_name == "FieldVAE":
            return FieldVAE(from_dict(VAEConfig, spec["config"]))
        if cls_name == "CascadedFlow":
            return CascadedFlow(from_dict(FlowConfig, spec["config"]), int(spec["latent_channels"]),
                                int(spec["latent_cells"]))
    except (KeyError, TypeError, ValueError, Fire3DError) as exc:
        raise Fire3DError(f"{where} does not describe a {cls_name} this backend can build ({exc}); the checkpoint "
                          "was written by another version: retrain it or use a matching backend.",
                          code="bad_checkpoint") from None
    raise Fire3DError(f"{where} names the network class {cls_name!r}, which this backend does not have "
                      "(PerceptionNet, FieldVAE, CascadedFlow).", code="bad_checkpoint")


def describe(module: nn.Module, **extra) -> dict:
    """The JSON that rebuilds ``module`` (its class and config)."""
    return {"format": FORMAT, "version": VERSION, "class": type(module).__name__, "config": to_dict(module.config),
            **extra}


def save_network(folder: str | Path, name: str, module: nn.Module, spec: dict) -> None:
    """Write ``name.json`` and ``name.safetensors`` into ``folder`` (each replaced whole, never half-written)."""
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    weights = {k: v.detach().float().contiguous().cpu() for k, v in module.state_dict().items()}
    tmp_w, tmp_j = folder / f".{name}.safetensors.tmp", folder / f".{name}.json.tmp"
    save_file(weights, str(tmp_w))
    tmp_j.write_text(json.dumps(spec, indent=1) + "\n")
    tmp_w.replace(folder / f"{name}.safetensors")
    tmp_j.replace(folder / f"{name}.json")


def has_network(folder: str | Path, name: str) -> bool:
    return (Path(folder) / f"{name}.json").is_file() and (Path(folder) / f"{name}.safetensors").is_file()


def read_spec(folder: str | Path, name: str) -> dict:
    path = Path(folder) / f"{name}.json"
    if not path.is_file():
        raise Fire3DError(f"{path} is missing: the checkpoint folder {folder} has no {name} network. Train it "
                          f"(python -m backend train {name} --out {folder}) or point --checkpoint at a complete "
                          "checkpoint.", code="bad_checkpoint")
    try:
        spec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise Fire3DError(f"{path} is not readable JSON ({exc}); the checkpoint is damaged: retrain or re-copy it.",
                          code="bad_checkpoint") from None
    if not isinstance(spec, dict) or spec.get("format") != FORMAT or spec.get("version") != VERSION:
        raise Fire3DError(f"{path} is not a {FORMAT} version {VERSION} file; it was written by another version "
                          "of the backend: retrain it or use a matching backend.", code="bad_checkpoint")
    return spec


def load_network(folder: str | Path, name: str, device: str = "cpu") -> tuple[nn.Module, dict]:
    """The network ``name`` of a checkpoint folder, weights loaded strictly, in eval mode; and its spec."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    spec = read_spec(folder, name)
    json_path, weights_path = Path(folder) / f"{name}.json", Path(folder) / f"{name}.safetensors"
    module = _build(str(spec.get("class")), spec, json_path)
    if not weights_path.is_file():
        raise Fire3DError(f"{weights_path} is missing: {json_path} has no weights beside it; re-copy the whole "
                          "checkpoint folder.", code="bad_checkpoint")
    try:
        state = load_file(str(weights_path))
    except (SafetensorError, OSError) as exc:
        raise Fire3DError(f"{weights_path} is not a readable safetensors file ({exc}); re-copy or retrain it.",
                          code="bad_checkpoint") from None
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    misshapen = [f"{k} {tuple(state[k].shape)} (needs {tuple(expected[k].shape)})" for k in expected
                 if k in state and state[k].shape != expected[k].shape]
    if missing or unexpected or misshapen:
        detail = "; ".join(part for part in (
            missing and f"missing {', '.join(missing[:3])}", unexpected and f"unexpected {', '.join(unexpected[:3])}",
            misshapen and f"wrong shape {', '.join(misshapen[:3])}") if part)
        raise Fire3DError(f"{weights_path} does not match the network {json_path} describes ({detail}): the two "
                          "files come from different trainings; re-copy the whole checkpoint folder.",
                          code="bad_checkpoint")
    module.load_state_dict(state, strict=True)
    return module.to(device).eval(), spec


def set_threads(cpu_threads: int) -> None:
    """Apply :attr:`LearnedConfig.cpu_threads` (0 leaves torch's default)."""
    if cpu_threads:
        torch.set_num_threads(cpu_threads)


def resolve_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise Fire3DError("--device cuda was asked for but torch sees no CUDA GPU; use --device cpu or auto.",
                          code="bad_option")
    return torch.device("cuda" if device == "cuda" or (device == "auto" and torch.cuda.is_available()) else "cpu")
