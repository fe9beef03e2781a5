"""An exponential moving average (EMA) of the trainable weights, the weights a run saves.

Diffusion Policy and robomimic's diffusion head evaluate an EMA of the weights rather than the
last step's: late in training, single steps on small batches jitter the weights, and the
average sits nearer the middle of where they wander. Here the checkpoint's weights are the
average, so everything that loads a checkpoint (``mrest eval``, ``mrest run``, the real-robot
path, the experiment runner) uses it with no switch of its own. The weights the optimiser is
still moving live in the resume state, so a killed run continues from them exactly.

The decay ramps up as ``min(decay, (1 + step) / (10 + step))`` (TensorFlow's
``ExponentialMovingAverage`` with ``num_updates``): the first steps' random weights are
forgotten quickly instead of dragging the average for thousands of steps.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


class WeightEMA:
    """EMA of ``params`` (the optimiser's list, in its order)."""

    def __init__(self, params: list[torch.nn.Parameter], decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"train.ema_decay must be in (0, 1) to average, got {decay}")
        self.params = params
        self.decay = decay
        self.shadow = [p.detach().clone() for p in params]

    def rate(self, step: int) -> float:
        """The decay used after optimiser step ``step`` (1-based)."""
        return min(self.decay, (1.0 + step) / (10.0 + step))

    @torch.no_grad()
    def update(self, step: int) -> None:
        """Fold the current weights in: shadow <- d * shadow + (1 - d) * weights."""
        torch._foreach_lerp_(self.shadow, [p.detach() for p in self.params],
                             1.0 - self.rate(step))

    @contextlib.contextmanager
    @torch.no_grad()
    def averaged(self) -> Iterator[list[torch.Tensor]]:
        """The average in the model's parameters for the ``with`` body (saving, evaluating);
        yields the online weights (copies), which are put back afterwards."""
        online = [p.detach().clone() for p in self.params]
        for p, s in zip(self.params, self.shadow, strict=True):
            p.copy_(s)
        try:
            yield online
        finally:
            for p, o in zip(self.params, online, strict=True):
                p.copy_(o)

    @torch.no_grad()
    def restore(self, online: list[torch.Tensor]) -> None:
        """After a resume loaded the saved (averaged) weights into the model: they become the
        shadow, and the model gets back the online weights the optimiser was moving."""
        if len(online) != len(self.params):
            raise ValueError(f"resume state has {len(online)} online weight tensors, the "
                             f"policy {len(self.params)}: not the run that saved it")
        self.shadow = [p.detach().clone() for p in self.params]
        for p, o in zip(self.params, online, strict=True):
            if p.shape != o.shape:
                raise ValueError(f"resume state's online weight of shape {tuple(o.shape)} "
                                 f"does not fit the parameter of shape {tuple(p.shape)}")
            p.copy_(o)
