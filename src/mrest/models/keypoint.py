"""Optional target token: a text-conditioned spatial soft-argmax over the slow stage's tokens.

Not in the paper (an inductive bias for small data, after spatial soft-argmax readouts of
visuomotor policies): a learned score per FiLM(text)-conditioned patch token, softmax over the
patch grid, the expected patch position (x, y) in [-1, 1] and the attended feature, embedded as
one extra token. It is appended to the slow tokens and passed through the mid stage to the head.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def patch_grid(num_tokens: int) -> tuple[int, torch.Tensor]:
    """(number of leading non-patch tokens, (P, 2) patch centres in [-1, 1]) for N tokens:
    a square grid, optionally after one CLS token (CLIP's layout)."""
    for lead in (0, 1):
        side = math.isqrt(num_tokens - lead)
        if side * side == num_tokens - lead and side > 0:
            c = (torch.arange(side, dtype=torch.float32) + 0.5) / side * 2 - 1
            yy, xx = torch.meshgrid(c, c, indexing="ij")
            return lead, torch.stack([xx.flatten(), yy.flatten()], dim=1)
    # no grid layout known: positions along one axis
    c = (torch.arange(num_tokens, dtype=torch.float32) + 0.5) / num_tokens * 2 - 1
    return 0, torch.stack([c, torch.zeros_like(c)], dim=1)


class TargetToken(nn.Module):
    """(B, N, W) conditioned tokens -> (B, 1, W) token of the attended location and feature."""

    def __init__(self, num_tokens: int, width: int):
        super().__init__()
        self.lead, grid = patch_grid(num_tokens)
        self.register_buffer("grid", grid, persistent=False)  # (P, 2)
        self.score = nn.Linear(width, 1)
        self.embed_xy = nn.Linear(2, width)
        self.norm = nn.LayerNorm(width)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        patches = tokens[:, self.lead:]                            # (B, P, W)
        attn = self.score(patches).squeeze(-1).softmax(dim=-1)     # (B, P)
        xy = attn @ self.grid                                      # (B, 2)
        feat = torch.einsum("bp,bpw->bw", attn, patches)           # (B, W)
        return self.norm(feat + self.embed_xy(xy))[:, None]        # (B, 1, W)
