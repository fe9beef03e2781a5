"""Camera fusion, as in the MResT appendix: one transformer per camera.

Each has 3 post-LN layers (width 256, 8 heads, feed-forward 768). In every layer each camera
self-attends within its own tokens, then cross-attends to the other camera's tokens (as they
were at the start of the layer, so the two towers update symmetrically). A CLS token per camera
is read out at the end.
"""

from __future__ import annotations

import torch
from torch import nn


class CrossCameraLayer(nn.Module):
    """Post-LN: x = LN(x + SA(x)); x = LN(x + CA(x, other)); x = LN(x + FF(x))."""

    def __init__(self, width: int, heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(width, ff_dim), nn.GELU(), nn.Dropout(dropout),
                                nn.Linear(ff_dim, width))
        self.norm1, self.norm2, self.norm3 = (nn.LayerNorm(width) for _ in range(3))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        """x: (B, N, W); other: (B, M, W) -> (B, N, W)."""
        x = self.norm1(x + self.drop(self.self_attn(x, x, x, need_weights=False)[0]))
        x = self.norm2(x + self.drop(self.cross_attn(x, other, other, need_weights=False)[0]))
        return self.norm3(x + self.drop(self.ff(x)))


class CameraFusion(nn.Module):
    """Two cross-attending camera towers; returns the two CLS vectors."""

    def __init__(self, width: int = 256, layers: int = 3, heads: int = 8, ff_dim: int = 768,
                 dropout: float = 0.1):
        super().__init__()
        self.cls = nn.Parameter(torch.randn(2, width) * 0.02)  # (camera, W)
        self.tower_a = nn.ModuleList(CrossCameraLayer(width, heads, ff_dim, dropout)
                                     for _ in range(layers))
        self.tower_b = nn.ModuleList(CrossCameraLayer(width, heads, ff_dim, dropout)
                                     for _ in range(layers))

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """a: (B, Na, W) third-person tokens; b: (B, Nb, W) wrist tokens -> (B, 2, W)."""
        bsz = a.shape[0]
        a = torch.cat([self.cls[0].expand(bsz, 1, -1), a], dim=1)
        b = torch.cat([self.cls[1].expand(bsz, 1, -1), b], dim=1)
        for layer_a, layer_b in zip(self.tower_a, self.tower_b, strict=True):
            a, b = layer_a(a, b), layer_b(b, a)
        return torch.stack([a[:, 0], b[:, 0]], dim=1)
