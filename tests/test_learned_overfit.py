"""The tiny preset learns: trained here for a few hundred steps on two small dev-split rooms, the
learned engine finds their objects and reconstructs them (the overfitting check of issue 13).

The rooms hold boxes and cabinets only: the tiny preset's 16³ grid cannot hold a 2 cm shelf board
or a chair leg (the small preset's 32³ grid is for those; its figures come from
``python -m backend.learned.bench compare``). About a minute of CPU on two cores.

Deterministic: training seeds the initial weights and every step's data from ``learned.seed``, and the
tiny preset runs torch on one thread, so each run trains the same weights (on this machine: AP25 1.0,
Chamfer 1.28 cm). Unseeded initial weights were what made one run in four miss the AP25 bound.
"""

import pytest

pytest.importorskip("torch")


def _boxy_dev_seeds(n: int, n_objects: int) -> list[int]:
    from backend.eval.synth.scene import build_scene
    from backend.learned.data import dev_seeds

    picked = []
    for seed in dev_seeds(100):
        if all(o.category in ("box", "cabinet") for o in build_scene("sparse", seed, n_objects).objects):
            picked.append(seed)
            if len(picked) == n:
                return picked
    pytest.skip("no boxy dev rooms among the first 100 seeds")


def test_tiny_preset_overfits_two_rooms(tmp_path):
    import torch

    from backend.learned.bench import engine_figures
    from backend.learned.config import preset
    from backend.learned.train import train

    threads = torch.get_num_threads()
    config = preset("tiny", {"train_steps": 400, "scene_objects": 2})
    seeds = _boxy_dev_seeds(2, config.scene_objects)
    logs = []
    half = preset("tiny", {"train_steps": 200, "scene_objects": 2})
    train("perception", half, tmp_path, ["sparse"], log=logs.append, seeds=seeds)
    train("perception", config, tmp_path, ["sparse"], log=logs.append, seeds=seeds)  # resumes at step 200
    assert "resuming perception from step 200" in logs
    train("vae", config, tmp_path, ["sparse"], log=logs.append, seeds=seeds)
    train("flow", config, tmp_path, ["sparse"], log=logs.append, seeds=seeds)

    rooms = sorted(p for p in (tmp_path / "data").iterdir() if p.is_dir())
    assert len(rooms) == 2
    figures = engine_figures(rooms, "learned", str(tmp_path))
    torch.set_num_threads(threads)  # training set one thread (the tiny preset's cpu_threads)
    print(figures)
    assert figures["AP25"] >= 0.9, figures
    assert figures["objects_empty"] == 0, figures
    assert figures["chamfer_cm"] <= 1.5, figures
