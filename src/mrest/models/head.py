"""Fast stage pieces: force-torque/proprio embedding and the action MLP head."""

from __future__ import annotations

import torch
from torch import nn


class VectorEmbed(nn.Module):
    """Concatenate the fast stage's (normalised, windowed) vector streams -> linear to width."""

    def __init__(self, in_dim: int, width: int = 256):
        super().__init__()
        self.proj = nn.Linear(in_dim, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in_dim) -> (B, width)."""
        return self.proj(x)


class ActionHead(nn.Module):
    """(two camera CLS + vector embedding) -> hidden layers of 512 -> action outputs."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 512, layers: int = 2,
                 dropout: float = 0.0):
        super().__init__()
        mods: list[nn.Module] = []
        d = in_dim
        for _ in range(layers):
            mods += [nn.Linear(d, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout)]
            d = hidden
        mods.append(nn.Linear(d, out_dim))
        self.mlp = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in_dim) -> (B, out_dim)."""
        return self.mlp(x)
