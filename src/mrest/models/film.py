"""FiLM: feature-wise affine modulation from a conditioning vector (Perez et al., 2018)."""

from __future__ import annotations

import torch
from torch import nn


class FiLM(nn.Module):
    """``x * (1 + dgamma(c)) + beta(c)``; zero-initialised so it starts as the identity."""

    def __init__(self, cond_dim: int, channels: int):
        super().__init__()
        self.channels = channels
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x: (B, C, H, W) or (B, N, C); cond: (B, cond_dim) -> same shape as x."""
        dgamma, beta = self.proj(cond).chunk(2, dim=-1)  # (B, C) each
        if x.dim() == 4:
            dgamma, beta = dgamma[:, :, None, None], beta[:, :, None, None]
        else:
            dgamma, beta = dgamma[:, None, :], beta[:, None, :]
        return x * (1.0 + dgamma) + beta
