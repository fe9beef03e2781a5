"""The normaliser that lives inside the policy: per-stream mean/std and the action layout.

Stats are buffers (saved with the weights) and also exported to the checkpoint JSON so a
checkpoint is readable without torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

MIN_STD = 1e-3


def _key(kind: str, name: str) -> str:
    return f"{kind}__{name}"


class Normalizer(nn.Module):
    """Per-stream ``(x - mean) / std`` for vector streams and the action; gripper layout."""

    def __init__(self, dims: dict[str, int]):
        super().__init__()
        self.names = tuple(dims)
        for name, d in dims.items():
            self.register_buffer(_key("mean", name), torch.zeros(d))
            self.register_buffer(_key("std", name), torch.ones(d))
        # gripper: index into the action (-1 = none) and its two values when discrete
        self.register_buffer("gripper_index", torch.tensor(-1))
        self.register_buffer("gripper_values", torch.tensor([0.0, 1.0]))
        self.register_buffer("gripper_discrete", torch.tensor(False))

    def mean(self, name: str) -> torch.Tensor:
        return getattr(self, _key("mean", name))

    def std(self, name: str) -> torch.Tensor:
        return getattr(self, _key("std", name))

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """x: (..., d) -> (..., d)."""
        return (x - self.mean(name)) / self.std(name)

    def unnormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return x * self.std(name) + self.mean(name)

    @torch.no_grad()
    def fit(self, samples: dict[str, np.ndarray], action: str | None = None,
            gripper_index: int | None = -1) -> None:
        """Fit from ``name -> (N, d)`` arrays; a 2-valued gripper dim becomes discrete."""
        for name, x in samples.items():
            x = np.asarray(x, dtype=np.float64).reshape(-1, self.mean(name).numel())
            self.mean(name).copy_(torch.from_numpy(x.mean(0)).float())
            self.std(name).copy_(torch.from_numpy(x.std(0)).float().clamp_min(MIN_STD))
        if action is None or gripper_index is None:
            return
        a = np.asarray(samples[action])
        gi = gripper_index % a.shape[1]
        values = np.unique(a[:, gi])
        self.gripper_index.fill_(gi)
        if 1 <= values.size <= 2:
            lo, hi = float(values[0]), float(values[-1])
            self.gripper_values.copy_(torch.tensor([lo, hi if hi != lo else lo + 1.0]))
            self.gripper_discrete.fill_(True)
            # a discrete gripper is not z-scored: its head output is a logit
            self.mean(action)[gi] = 0.0
            self.std(action)[gi] = 1.0

    @property
    def discrete_gripper(self) -> int | None:
        """Index of the discrete gripper dimension of the action, or None."""
        return int(self.gripper_index) if bool(self.gripper_discrete) else None

    def to_json(self) -> dict[str, Any]:
        return {
            "mean": {n: self.mean(n).tolist() for n in self.names},
            "std": {n: self.std(n).tolist() for n in self.names},
            "gripper_index": int(self.gripper_index),
            "gripper_values": self.gripper_values.tolist(),
            "gripper_discrete": bool(self.gripper_discrete),
        }
