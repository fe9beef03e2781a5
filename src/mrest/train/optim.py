"""AdamW with a linear warm-up from 0 followed by cosine decay to 0 (per step)."""

from __future__ import annotations

import math

import torch


def make_optimizer(params: list[torch.nn.Parameter], lr: float, weight_decay: float,
                   fused: bool = True) -> torch.optim.AdamW:
    """AdamW; biases, norms and embeddings (1-D or learned tokens) get no weight decay.

    ``fused``: torch's single-kernel-per-tensor AdamW, where every parameter's device has
    it (CPU, CUDA). Same update rule as the multi-tensor ``foreach`` path it replaces; on the
    cpu preset's ~180 small tensors it runs the step about 2x faster (the per-tensor ops of
    ``foreach`` dominate there), and its float32 rounding differs at the last-bit level.
    """
    decay = [p for p in params if p.dim() >= 2]
    no_decay = [p for p in params if p.dim() < 2]
    groups = [{"params": decay, "weight_decay": weight_decay},
              {"params": no_decay, "weight_decay": 0.0}]
    kind = {"fused": True} if fused and _fused_supported(params) else {"foreach": True}
    return torch.optim.AdamW(groups, lr=lr, **kind)


def _fused_supported(params: list[torch.nn.Parameter]) -> bool:
    return all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)


def warmup_cosine(step: int, warmup_steps: int, total_steps: int) -> float:
    """LR multiplier at ``step``: ramps 0 -> 1 over ``warmup_steps``, then cosine to 0."""
    if warmup_steps > 0 and step < warmup_steps:
        return step / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def make_scheduler(opt: torch.optim.Optimizer, warmup_steps: int, total_steps: int
                   ) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: warmup_cosine(s, warmup_steps, total_steps))
