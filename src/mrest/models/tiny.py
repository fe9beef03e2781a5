"""Tiny configurations for tests and smoke runs (seconds on a CPU), shared across test suites."""

from __future__ import annotations

from pathlib import Path

from mrest.configs import Config, PolicyConfig, TrainConfig, VLMConfig


def tiny_policy_config() -> PolicyConfig:
    """A few thousand parameters per part; same architecture as the paper's."""
    return PolicyConfig(image_size=32, wrist_image_size=32, wrist_widths=(8, 16),
                        wrist_blocks=(1, 1), wrist_stem_pool=False, width=32, fusion_layers=2,
                        heads=4, ff_dim=64, dropout=0.1, head_hidden=32)


def tiny_config(clip_dir: str | Path, **train_kwargs) -> Config:
    """A tiny config over a tiny random CLIP saved at ``clip_dir`` (see ``save_tiny_clip``)."""
    train = TrainConfig(epochs=2, batch_size=8, lr=1e-3, warmup_epochs=0.5, steps_per_epoch=3,
                        log_every_steps=1, **train_kwargs)
    return Config(preset="tiny", vlm=VLMConfig(backend="hf-clip", path=str(clip_dir)),
                  policy=tiny_policy_config(), train=train)
