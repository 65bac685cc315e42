"""The learned FIRE3D engine in torch.

- :mod:`.config`: every network size, training and sampling setting, and the presets.
- :mod:`.perception_net`: point encoder + DETR-style decoder (validity, binned box, point masks).
- :mod:`.latent`: the per-object VAE (TSDF + PBR voxel field → shape and material latents).
- :mod:`.flow`: point-cloud-conditioned rectified flow in the latents (shape → material), packed batches.
- :mod:`.data`: training examples from the scene generator's dev split.
- :mod:`.checkpoint`: a checkpoint folder (JSON + safetensors per network), loaded strictly.
- :mod:`.engines`: ``LearnedPerception`` and ``LearnedReconstruction`` behind the stage protocols.
- :mod:`.train`: ``python -m backend train perception|vae|flow`` (one process or torchrun DDP).

Only this package imports torch; nothing here downloads anything.
"""
