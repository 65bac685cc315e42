"""The learned FIRE3D engine in torch.

- :mod:`.config`: every network size, training and sampling setting, and the presets.
- :mod:`.perception_net`: point encoder + DETR-style decoder (validity, binned box, point masks).
- :mod:`.latent`: the per-object VAE (TSDF + PBR voxel field → shape and material latents).
- :mod:`.flow`: point-cloud-conditioned rectified flow in the latents (shape → material), packed batches.
- :mod:`.data`: training examples from the scene generator's dev split.
- :mod:`.checkpoint`: a checkpoint folder (JSON + safetensors per network), loaded strictly.
- :mod:`.engines`: ``LearnedPerception`` and ``LearnedReconstruction`` behind the stage protocols.
- :mod:`.train`: ``python -m backend train perception|vae|flow`` (one process or torchrun DDP).

- :mod:`.record`: a checkpoint's recorded benchmark, which ``--engine auto`` reads (torch-free).
- :mod:`.bench`: learned vs geometric figures, batching speed-up, the paper preset's size and speed.

Use::

    python -m backend train perception --preset small --out ckpt/    # then vae, then flow (same --out)
    torchrun --nproc-per-node 2 -m backend train vae --out ckpt/      # the same, data-parallel (DDP)
    python -m backend.learned.bench compare --checkpoint ckpt/ --tier sparse --seeds 0-11 --record
    python -m backend reconstruct CAPTURE -o SCENE --engine learned --checkpoint ckpt/

Only this package imports torch; nothing here downloads anything.
"""
