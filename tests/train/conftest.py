"""Fixtures for training tests: a synthetic 3-episode dataset and a tiny random CLIP."""

from __future__ import annotations

import pytest
import torch

from mrest.data.synthetic import write_synthetic_dataset
from mrest.models.vlm.tiny_clip import save_tiny_clip


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory):
    return save_tiny_clip(tmp_path_factory.mktemp("clip"), image_size=32, patch_size=8)


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "ds", episodes=3,
                                   seconds=1.0, image_hw=(32, 32))
