"""Optional keypoint tokens: text-conditioned spatial soft-argmaxes over the slow stage's tokens.

Not in the paper (an inductive bias for small data, after spatial soft-argmax readouts of
visuomotor policies): per query, a learned score per FiLM(text)-conditioned patch token,
softmax over the patch grid, the expected patch position (x, y) in [-1, 1] and the attended
feature, embedded as one extra token. They are appended to the slow tokens and passed through
the mid stage to the head. Query 0 is the named object ("target"); query 1, when enabled, is
where it has to go ("goal").

Query 0 can also start from the frozen VLM's own grounding: where the backbone has a
patch-text similarity (``VLMBackbone.patch_text_logits``), those logits are added to its
learned score, times a learned gain. Training can supervise each query's world position
(:class:`KeypointHead`), with labels taken from the episode's privileged metadata.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

KEYPOINT_NAMES: tuple[str, ...] = ("target", "goal")
"""Meaning of each query, in order."""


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


def _square_grid(num_tokens: int) -> tuple[int, int] | None:
    """(leading tokens, grid side) when ``num_tokens`` has a square patch grid, else None."""
    lead, grid = patch_grid(num_tokens)
    side = math.isqrt(len(grid))
    return (lead, side) if side * side == len(grid) else None


def pooled_token_count(num_tokens: int, pool: int) -> int:
    """Tokens left after :func:`pool_patches` by ``pool`` (a grid side not divisible by it
    keeps a last, narrower row and column)."""
    sq = _square_grid(num_tokens)
    if pool <= 1 or sq is None:
        return num_tokens
    return sq[0] + math.ceil(sq[1] / pool) ** 2


def pool_patches(tokens: torch.Tensor, pool: int) -> torch.Tensor:
    """(B, N, W) tokens -> (B, N', W): the square patch grid average-pooled by ``pool`` per
    side, leading tokens (CLIP's CLS) kept; unchanged when N has no square grid."""
    sq = _square_grid(tokens.shape[1])
    if pool <= 1 or sq is None:
        return tokens
    (lead, side), (b, _, w) = sq, tokens.shape
    patches = tokens[:, lead:].transpose(1, 2).reshape(b, w, side, side)   # (B, W, S, S)
    pooled = F.avg_pool2d(patches, pool, ceil_mode=True)                  # (B, W, S', S')
    return torch.cat([tokens[:, :lead], pooled.flatten(2).transpose(1, 2)], dim=1)


class TargetToken(nn.Module):
    """(B, N, W) conditioned tokens [+ (B, P) prior logits for query 0] -> (B, K, W) tokens."""

    def __init__(self, num_tokens: int, width: int, queries: int = 1):
        super().__init__()
        self.lead, grid = patch_grid(num_tokens)
        self.queries = int(queries)
        self.register_buffer("grid", grid, persistent=False)  # (P, 2)
        self.score = nn.Linear(width, self.queries)
        self.embed_xy = nn.Linear(2, width)
        self.norm = nn.LayerNorm(width)
        # zero gain at init would hide the prior from the first steps; one trusts it as given
        self.prior_gain = nn.Parameter(torch.ones(1))

    def attention(self, tokens: torch.Tensor, prior: torch.Tensor | None = None
                  ) -> torch.Tensor:
        """-> (B, K, P) softmax over the patch grid per query."""
        patches = tokens[:, self.lead:]                              # (B, P, W)
        logits = self.score(patches).transpose(1, 2)                 # (B, K, P)
        if prior is not None:
            bonus = torch.zeros_like(logits)
            bonus[:, 0] = self.prior_gain * prior[:, -patches.shape[1]:].to(logits.dtype)
            logits = logits + bonus
        return logits.softmax(dim=-1)

    def forward(self, tokens: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        attn = self.attention(tokens, prior)                         # (B, K, P)
        xy = attn @ self.grid                                        # (B, K, 2)
        feat = attn @ tokens[:, self.lead:]                          # (B, K, W)
        return self.norm(feat + self.embed_xy(xy))                   # (B, K, W)


class KeypointHead(nn.Module):
    """(B, K, W) keypoint tokens -> (B, K, 2) world (x, y) in metres (auxiliary supervision).

    Predictions are ``centre + scale_m * linear(token)``; ``centre`` is fitted from the labels
    before training (:meth:`fit_centre`) so the linear maps only learn offsets."""

    def __init__(self, width: int, queries: int, scale_m: float = 0.1):
        super().__init__()
        self.proj = nn.ModuleList(nn.Linear(width, 2) for _ in range(queries))
        self.scale_m = float(scale_m)
        self.register_buffer("centre", torch.zeros(queries, 2))

    def fit_centre(self, labels: torch.Tensor, valid: torch.Tensor) -> None:
        """(M, K, 2) labels, (M, K) valid -> centre = mean of the valid labels per query."""
        v = valid.float()[..., None]
        mean = (labels.float() * v).sum(0) / v.sum(0).clamp(min=1.0)
        self.centre.copy_(mean)

    def offsets(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, K, W) -> (B, K, 2) predictions relative to ``centre``, in units of ``scale_m``."""
        return torch.stack([p(tokens[:, k]) for k, p in enumerate(self.proj)], dim=1)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.centre + self.offsets(tokens) * self.scale_m    # (B, K, 2)

    def loss(self, tokens: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor
             ) -> torch.Tensor:
        """Squared error in units of ``scale_m``, averaged over the valid (B, K) entries."""
        err = ((self(tokens) - labels.to(tokens.dtype)) / self.scale_m).pow(2).sum(-1)  # (B, K)
        return masked_mean(err, valid)


def masked_mean(err: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``err`` over the entries where ``valid`` (same shape) holds; 0 when none do."""
    v = valid.to(err.device, err.dtype)
    return (err * v).sum() / v.sum().clamp(min=1.0)
