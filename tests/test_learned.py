"""The learned engine's contracts that need no training: checkpoints load strictly or fail with a
message naming the file, engine choice says why, packed batches equal one-at-a-time sampling, and
the paper preset builds and runs."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from backend.config import load_config  # noqa: E402
from backend.engines import choose_engines  # noqa: E402
from backend.errors import Fire3DError  # noqa: E402
from backend.learned import checkpoint  # noqa: E402
from backend.learned.config import preset  # noqa: E402
from backend.learned.flow import CascadedFlow  # noqa: E402
from backend.learned.latent import FieldVAE  # noqa: E402
from backend.learned.perception_net import PerceptionNet  # noqa: E402
from backend.perception.engines import ENGINES as PERCEPTION  # noqa: E402
from backend.reconstruction.engines import ENGINES as RECONSTRUCTION  # noqa: E402


def _tiny_checkpoint(folder):
    cfg = preset("tiny")
    torch.manual_seed(0)
    nets = {"perception": PerceptionNet(cfg.perception), "vae": FieldVAE(cfg.vae),
            "flow": CascadedFlow(cfg.flow, cfg.vae.latent_channels, cfg.vae.resolution // 4)}
    for name, net in nets.items():
        extra = {"latent_channels": net.latent_channels, "latent_cells": net.latent_cells} if name == "flow" else {}
        checkpoint.save_network(folder, name, net, checkpoint.describe(net, **extra))
    return nets


def test_learned_engine_without_checkpoint_says_how_to_get_one():
    from backend.learned.record import SHIPPED_CHECKPOINT

    with pytest.raises(Fire3DError, match="--checkpoint") as raised:
        choose_engines(load_config({"engine": "learned"}))
    # It is not used silently (it loses to geometric), but the message points at the shipped one.
    assert str(SHIPPED_CHECKPOINT) in str(raised.value)
    assert (SHIPPED_CHECKPOINT / "MODEL_CARD.md").is_file()


def test_shipped_checkpoint_loads_strictly_and_auto_keeps_geometric_by_its_benchmark():
    from backend.learned.record import SHIPPED_CHECKPOINT, read_benchmark

    for name in ("perception", "vae", "flow"):
        checkpoint.load_network(SHIPPED_CHECKPOINT, name, torch.device("cpu"))
    size = sum(p.stat().st_size for p in SHIPPED_CHECKPOINT.iterdir())
    assert size <= 30 * 2**20, size
    record = read_benchmark(SHIPPED_CHECKPOINT)
    choice = choose_engines(load_config({"checkpoint": str(SHIPPED_CHECKPOINT)}))
    wins = record["beats_geometric"]["perception"] and record["beats_geometric"]["reconstruction"]
    assert choice.reconstruction == ("learned" if wins else "geometric"), choice.reason


def test_missing_network_file_is_named(tmp_path):
    config = load_config({"engine": "learned", "checkpoint": str(tmp_path)})
    with pytest.raises(Fire3DError, match=r"perception\.json is missing"):
        PERCEPTION.create("learned", config)


def test_mismatched_weights_name_the_file_and_the_tensors(tmp_path):
    _tiny_checkpoint(tmp_path)
    spec = json.loads((tmp_path / "vae.json").read_text())
    spec["config"]["width"] = 16  # the JSON now describes other sizes than the weights beside it
    (tmp_path / "vae.json").write_text(json.dumps(spec))
    config = load_config({"engine": "learned", "checkpoint": str(tmp_path)})
    with pytest.raises(Fire3DError, match=r"vae\.safetensors does not match .*wrong shape"):
        RECONSTRUCTION.create("learned", config)
    (tmp_path / "flow.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(Fire3DError, match=r"flow\.safetensors is not a readable safetensors file"):
        checkpoint.load_network(tmp_path, "flow")


def test_checkpoint_round_trip_is_exact(tmp_path):
    nets = _tiny_checkpoint(tmp_path)
    loaded, _ = checkpoint.load_network(tmp_path, "perception")
    for k, v in nets["perception"].state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])


def test_unknown_engine_lists_the_registered_ones():
    with pytest.raises(Fire3DError, match="geometric, ground_truth, learned"):
        PERCEPTION.load("transformer")
    with pytest.raises(Fire3DError, match="geometric, learned"):
        RECONSTRUCTION.load("nerf")


def _record(folder, learned_ap, learned_chamfer):
    record = {"format": "fire3d-benchmark", "version": 1, "tier": "sparse", "seeds": "0-11",
              "learned": {"AP25": learned_ap, "chamfer_cm": learned_chamfer},
              "geometric": {"AP25": 0.9, "chamfer_cm": 1.3},
              "beats_geometric": {"perception": learned_ap > 0.9, "reconstruction": learned_chamfer < 1.3}}
    (folder / "benchmark.json").write_text(json.dumps(record))


def test_auto_runs_learned_only_when_its_recorded_benchmark_wins(tmp_path):
    choice = choose_engines(load_config({}))
    assert (choice.perception, choice.reconstruction) == ("geometric", "geometric")
    assert "no learned checkpoint" in choice.reason

    with pytest.raises(Fire3DError, match="does not exist"):
        choose_engines(load_config({"checkpoint": str(tmp_path / "typo")}))

    choice = choose_engines(load_config({"checkpoint": str(tmp_path)}))
    assert choice.name == "geometric" and "no recorded benchmark" in choice.reason

    _record(tmp_path, 0.5, 2.0)
    choice = choose_engines(load_config({"checkpoint": str(tmp_path)}))
    assert choice.name == "geometric" and "does not beat" in choice.reason and "AP25 0.500 vs 0.900" in choice.reason

    _record(tmp_path, 0.95, 1.0)
    choice = choose_engines(load_config({"checkpoint": str(tmp_path)}))
    assert (choice.perception, choice.reconstruction) == ("learned", "learned") and "beats" in choice.reason


def test_packed_batch_gives_the_same_objects_as_one_at_a_time():
    from dataclasses import replace

    from backend.learned.bench import synthetic_conditions
    from backend.learned.engines import sample_fields

    cfg = preset("tiny")
    torch.manual_seed(1)
    vae = FieldVAE(cfg.vae).eval()
    flow = CascadedFlow(cfg.flow, cfg.vae.latent_channels, cfg.vae.resolution // 4).eval()
    for net in (flow.shape, flow.material):  # untrained output layers are zero: make the flow do something
        torch.nn.init.normal_(net.out.weight, std=0.05)
    conditions = synthetic_conditions(5, 100, seed=3)
    conditions[2] = conditions[2][:17]  # objects with different point counts share the packed batch
    keys = list(range(5))
    one = sample_fields(vae, flow, conditions, keys, replace(cfg, batch_objects=1), torch.device("cpu"))
    packed = sample_fields(vae, flow, conditions, keys, replace(cfg, batch_objects=5), torch.device("cpu"))
    assert one.shape == (5, 6, 16, 16, 16)
    assert np.abs(one - packed).max() < 1e-4
    assert np.abs(one[0] - one[1]).max() > 1e-3  # and the objects do differ


def test_cancelled_learned_job_stops_between_sampling_chunks_and_leaves_nothing(small_capture, tmp_path):
    from backend.errors import Cancelled
    from backend.job import Job
    from backend.pipeline import run_reconstruction

    _tiny_checkpoint(tmp_path / "ckpt")
    out = tmp_path / "scene"
    config = load_config({"engine": "learned", "checkpoint": str(tmp_path / "ckpt"),
                          "perception": {"engine": "ground_truth"}, "learned": {"batch_objects": 1}})
    job = Job()
    messages = []

    def cancel_after_the_first_chunk(stage, fraction, message):
        messages.append(message)
        if message.startswith("sampled 1 of"):
            job.token.cancel()

    job.progress = cancel_after_the_first_chunk
    with pytest.raises(Cancelled) as raised:
        run_reconstruction(small_capture, out, config, job)
    sampled = [m for m in messages if m.startswith("sampled")]
    assert sampled == ["sampled 0 of 4 objects", "sampled 1 of 4 objects"], messages
    # It stopped inside the sampling loop, before the second chunk, not at the end of the stage.
    assert any(entry.name == "sample_fields" for entry in raised.traceback)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_paper_preset_builds_and_runs_a_forward_pass():
    cfg = preset("paper")
    net = PerceptionNet(cfg.perception).eval()
    vae = FieldVAE(cfg.vae)
    flow = CascadedFlow(cfg.flow, cfg.vae.latent_channels, cfg.vae.resolution // 4).eval()
    count = sum(p.numel() for m in (net, vae, flow) for p in m.parameters())
    print(f"paper preset: {count / 1e6:.1f} M parameters")
    assert count > 20e6
    with torch.no_grad():  # every paper network on a small input (full size: python -m backend.learned.bench paper)
        out = net(torch.randn(1, 64, 9))
        assert out["masks"].shape == (1, cfg.perception.queries, 64)
        C, W = cfg.vae.latent_channels, cfg.flow.condition_width
        volume, code = torch.randn(1, W + 1, 4, 4, 4), torch.randn(1, W)
        shape = flow.shape(torch.randn(1, C, 4, 4, 4), torch.rand(1), volume, code)
        material = flow.material(torch.randn(1, C, 4, 4, 4), torch.rand(1), volume, code, shape)
        field = vae.decode(shape, material)
    assert field.shape == (1, 6, 16, 16, 16)
    assert float(field[:, 0].abs().max()) <= 1.0 and 0.0 <= float(field[:, 1:].min())


def test_train_command_refuses_bad_input_with_exit_2(tmp_path, capsys):
    from backend.cli import main

    assert main(["train", "vae", "--out", str(tmp_path / "ck"), "--tiers", "bogus"]) == 2
    assert "unknown tier(s) bogus" in capsys.readouterr().err
    assert main(["train", "flow", "--out", str(tmp_path / "ck"), "--learned.vae.resolution", "30"]) == 2
    assert not (tmp_path / "ck").exists()


def test_training_never_sees_the_test_split(tmp_path):
    from backend.learned.train import train

    with pytest.raises(Fire3DError, match="test split"):
        train("vae", preset("tiny"), tmp_path, ["sparse"], seeds=[1005])
