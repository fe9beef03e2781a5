"""Shared fixtures: sys.path for the test suites and policies, the shared tiny checkpoint."""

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
def synthetic_checkpoint(tiny_trained_run):
    """A checkpoint written by mrest.train on a tiny synthetic dataset (suite "synthetic")."""
    return tiny_trained_run[0]
