"""Shared fixtures: sys.path for the test suites and policies, a real tiny trained checkpoint."""

import sys
from pathlib import Path

import pytest
import torch

# Reuse the runtime tests' small real StagedPolicy (StagedConvNet); spawned workers inherit
# sys.path, so they can import it (and reach_env) too.
_HERE = Path(__file__).parent
for p in (_HERE, _HERE.parent / "runtime"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def synthetic_checkpoint(tmp_path_factory):
    """A checkpoint written by mrest.train on a tiny synthetic dataset (suite "synthetic")."""
    from mrest.data.synthetic import write_synthetic_dataset
    from mrest.models.tiny import tiny_config
    from mrest.models.vlm.tiny_clip import save_tiny_clip
    from mrest.train.loop import train

    root = tmp_path_factory.mktemp("ckpt")
    clip = save_tiny_clip(root / "clip", image_size=32, patch_size=8)
    data = write_synthetic_dataset(root / "data", episodes=3, seconds=1.0, image_hw=(32, 32))
    cfg = tiny_config(clip)
    cfg.train.epochs, cfg.train.steps_per_epoch = 1, 2
    return train(cfg, data, root / "run", quiet=True).checkpoint
