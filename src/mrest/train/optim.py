"""AdamW with a linear warm-up from 0 followed by cosine decay to 0 (per step).

The schedule is ``transformers.get_cosine_schedule_with_warmup`` (transformers is already a
dependency, for hf-clip): the closed form is the same as the one mrest wrote by hand before
(``lr * step / warmup`` during the warm-up, then ``lr * (1 + cos(pi * progress)) / 2``),
bit for bit on every step the training loop reaches (0 to ``total_steps``), and its
``LambdaLR`` state dict resumes the same way (``tests/train/test_optim.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch


def make_optimizer(params: list[torch.nn.Parameter], lr: float, weight_decay: float,
                   fused: bool = True, scaled: Sequence[torch.nn.Parameter] = (),
                   lr_scale: float = 1.0) -> torch.optim.AdamW:
    """AdamW; biases, norms and embeddings (1-D or learned tokens) get no weight decay.

    ``fused``: torch's single-kernel-per-tensor AdamW, where every parameter's device has
    it (CPU, CUDA). Same update rule as the multi-tensor ``foreach`` path it replaces; on the
    cpu preset's ~180 small tensors it runs the step about 2x faster (the per-tensor ops of
    ``foreach`` dominate there), and its float32 rounding differs at the last-bit level.

    ``scaled``: those of ``params`` that learn at ``lr * lr_scale`` (a finetuned backbone,
    ``train.backbone_lr_scale``), in two more groups after the two above; with a scale of 1
    they stay in the first two, so the optimiser's state is the one without them.
    """
    slow = {id(p) for p in scaled} if lr_scale != 1.0 else set()
    groups = _decay_groups([p for p in params if id(p) not in slow], lr, weight_decay)
    if slow:
        groups += _decay_groups([p for p in params if id(p) in slow], lr * lr_scale,
                                weight_decay)
    kind = {"fused": True} if fused and _fused_supported(params) else {"foreach": True}
    return torch.optim.AdamW(groups, lr=lr, **kind)


def _decay_groups(params: list[torch.nn.Parameter], lr: float, weight_decay: float
                  ) -> list[dict]:
    """Two optimiser groups at ``lr``: matrices with weight decay, the rest without."""
    return [{"params": [p for p in params if p.dim() >= 2], "weight_decay": weight_decay,
             "lr": lr},
            {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0, "lr": lr}]


def _fused_supported(params: list[torch.nn.Parameter]) -> bool:
    return all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)


def make_scheduler(opt: torch.optim.Optimizer, warmup_steps: int, total_steps: int,
                   movable: bool = False) -> torch.optim.lr_scheduler.LambdaLR:
    """Per-step LR multiplier: ramps 0 -> 1 over ``warmup_steps``, then cosine to 0 at
    ``total_steps`` (call ``.step()`` after every optimiser step).

    ``movable``: the same values from a :class:`WarmupCosine`, whose horizon
    :func:`move_horizon` can shift mid-run (``train.time_budget_s``); its state (horizon and
    knot) travels in the scheduler's state dict, so a resumed run continues the moved one."""
    if movable:
        return torch.optim.lr_scheduler.LambdaLR(opt, WarmupCosine(warmup_steps, total_steps))
    # imported here: transformers takes about a second to import, and only training needs it
    from transformers import get_cosine_schedule_with_warmup

    return get_cosine_schedule_with_warmup(opt, num_warmup_steps=warmup_steps,
                                           num_training_steps=total_steps)


class WarmupCosine:
    """transformers' warm-up + cosine multiplier (the same arithmetic, so the same floats),
    with a horizon that can move: after :meth:`move`, the cosine's progress goes on from
    where it was at that step (the knot) to 1 at the new horizon, so the learning rate stays
    continuous and keeps falling.

    A callable object rather than a function: ``LambdaLR.state_dict`` saves its attributes."""

    def __init__(self, warmup_steps: int, total_steps: int):
        self.warmup, self.total = int(warmup_steps), int(total_steps)
        self.knot_step, self.knot_progress = self.warmup, 0.0

    def progress(self, step: int) -> float:
        """The cosine's progress at ``step`` (0 at the warm-up's end, 1 at the horizon)."""
        frac = float(step - self.knot_step) / float(max(1, self.total - self.knot_step))
        return self.knot_progress + (1.0 - self.knot_progress) * frac

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return float(step) / float(max(1, self.warmup))
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * 0.5 * 2.0 * self.progress(step))))

    def move(self, step: int, total_steps: int, warmup_steps: int | None = None) -> None:
        """Horizon to ``total_steps`` from ``step`` on; ``warmup_steps``, if given, re-sizes the
        warm-up too (only while it has not ended: the learning rate then jumps once)."""
        if warmup_steps is not None and step < self.warmup:
            self.warmup = self.knot_step = int(warmup_steps)
        if step > self.knot_step:
            self.knot_progress, self.knot_step = self.progress(step), step
        self.total = max(int(total_steps), step)


def move_horizon(sched: torch.optim.lr_scheduler.LambdaLR, step: int, total_steps: int,
                 warmup_steps: int | None = None) -> torch.optim.lr_scheduler.LambdaLR:
    """A scheduler over ``sched``'s optimiser whose :class:`WarmupCosine` ends at
    ``total_steps`` (``step`` steps taken); the optimiser's learning rate is set for it."""
    fn = sched.lr_lambdas[0]
    if not isinstance(fn, WarmupCosine):
        raise TypeError("move_horizon needs a make_scheduler(..., movable=True) scheduler")
    fn.move(step, total_steps, warmup_steps)
    return torch.optim.lr_scheduler.LambdaLR(sched.optimizer, fn, last_epoch=step - 1)
