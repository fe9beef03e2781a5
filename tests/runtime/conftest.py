"""Shared fixtures of the runtime tests: a real tiny checkpoint trained by ``mrest.train``."""

import pytest


@pytest.fixture(scope="session")
def runtime_checkpoint(tmp_path_factory):
    """(checkpoint dir, dataset dir, tiny CLIP dir) from a short run on synthetic data."""
    from mrest.data.synthetic import write_synthetic_dataset
    from mrest.models.tiny import tiny_config
    from mrest.models.vlm.tiny_clip import save_tiny_clip
    from mrest.train.loop import train

    root = tmp_path_factory.mktemp("runtime_ckpt")
    clip = save_tiny_clip(root / "clip", image_size=32, patch_size=8)
    data = write_synthetic_dataset(root / "data", episodes=2, seconds=1.0, image_hw=(32, 32))
    cfg = tiny_config(clip)
    cfg.train.epochs, cfg.train.steps_per_epoch = 1, 2
    return train(cfg, data, root / "run", quiet=True).checkpoint, data, clip
