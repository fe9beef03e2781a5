"""Shared fixtures for model tests: a tiny random CLIP saved to disk, tiny configs."""

from __future__ import annotations

import pytest
import torch

from mrest.models.vlm.tiny_clip import save_tiny_clip


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_clip_dir(tmp_path_factory):
    return save_tiny_clip(tmp_path_factory.mktemp("tiny_clip"), image_size=32, patch_size=8)
