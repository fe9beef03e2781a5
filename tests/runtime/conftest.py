"""Shared fixtures of the runtime tests."""

import pytest


@pytest.fixture(scope="session")
def runtime_checkpoint(tiny_trained_run):
    """(checkpoint dir, dataset dir, tiny CLIP dir) from a short run on synthetic data."""
    return tiny_trained_run
