"""Action chunks: a stage output that holds the next ``horizon`` actions, and their blending.

A chunking policy's last stage returns, at its tick ``tau``, the actions for ``tau``,
``tau + step``, ... ``tau + (horizon - 1) * step`` (``step`` = the action stream's period). A
chunk is a stage output like any other: it has a tick time and becomes available after the
stage's latency. Whoever applies actions blends, for the control time ``t``, the entry for ``t``
of every chunk available that covers ``t`` (ACT's temporal ensembling: weights
``exp(-decay * i)``, ``i = 0`` for the oldest chunk, so with a small ``decay`` all chunks count
nearly alike, a large one follows the oldest chunk, nearly open loop, and a negative one the
newest, LeRobot's sign convention). The decay is an evaluation-time setting: ``mrest eval``
and ``mrest run`` take ``--chunk-decay`` to blend a trained policy's chunks differently
(:func:`set_chunk_decay`). This one implementation serves training-time validation, ``mrest
eval`` (the virtual clock) and ``mrest run`` (the wall clock), through
``PolicyStepper.action_at``.

Discrete action dimensions (a binary gripper) are blended as numbers and then snapped to the
nearer of their two values, so a blend never commands a half-open gripper that no chunk asked
for.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class TimedOutput(Protocol):
    tick_ns: int
    value: Any


@dataclass(frozen=True)
class ChunkBlend:
    """How a chunked last stage's outputs become one action at a control time."""

    horizon: int
    """Actions per chunk (1 = no chunking: the newest output is the action)."""
    step_ns: int
    """Time between consecutive actions of a chunk (the action stream's period)."""
    decay: float = 0.01
    """Temporal-ensembling weight decay per chunk, oldest first (ACT: 0.01; negative favours
    the newest chunks)."""
    discrete: tuple[tuple[int, float, float], ...] = ()
    """(dim, low, high) of each two-valued action dimension (snapped after blending)."""

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.step_ns <= 0:
            raise ValueError(f"chunk horizon must be >= 1 and step > 0, got {self.horizon}, "
                             f"{self.step_ns} ns")
        if not np.isfinite(self.decay):
            raise ValueError(f"chunk blend decay must be a finite number, got {self.decay}")

    def entry(self, tick_ns: int, t_ns: int) -> int:
        """Index of the chunk entry for control time ``t_ns`` in a chunk ticked at ``tick_ns``
        (may lie outside ``0..horizon-1``: the chunk does not cover ``t_ns``)."""
        return int(np.floor((t_ns - tick_ns) / self.step_ns + 0.5))

    def blend(self, outputs: Sequence[TimedOutput], t_ns: int) -> np.ndarray | None:
        """The action for control time ``t_ns`` from ``outputs`` (oldest first, each
        ``value`` a (1, horizon, A) or (horizon, A) chunk) -> (A,) float32, None if empty.

        Chunks that do not cover ``t_ns`` are left out; if none does (every chunk is older
        than its horizon), the newest chunk's last action is held."""
        if not outputs:
            return None
        chunks, weights = [], []
        for out in outputs:
            j = self.entry(out.tick_ns, t_ns)
            if 0 <= j < self.horizon:
                chunks.append(_chunk(out.value)[j])
                weights.append(len(weights))
        if not chunks:
            return _finish(_chunk(outputs[-1].value)[-1].copy(), self.discrete)
        logw = -self.decay * np.asarray(weights, np.float64)
        w = np.exp(logw - logw.max())  # the same ratios; a negative decay cannot overflow
        blended = (np.stack(chunks).astype(np.float64) * w[:, None]).sum(0) / w.sum()
        return _finish(blended.astype(np.float32), self.discrete)


def check_chunk_decay(horizon: int, decay: float) -> None:
    """Refuse ``decay`` for a policy with chunks of ``horizon`` actions: a single-step policy
    (horizon 1) has nothing to blend, and the decay must pass every blend's check."""
    if horizon <= 1:
        from mrest.errors import ConfigError

        raise ConfigError("--chunk-decay: this policy predicts one action per tick "
                          "(policy.action_chunk=1), so it has no chunks to blend")
    ChunkBlend(horizon, 1, float(decay))


def set_chunk_decay(policy: Any, decay: float) -> None:
    """Blend ``policy``'s action chunks with ``decay`` from now on, wherever it runs (the
    ``--chunk-decay`` of ``mrest eval`` and ``mrest run``; its weights are untouched)."""
    blend = getattr(policy, "chunk_blend", None)
    check_chunk_decay(1 if blend is None else blend.horizon, decay)
    policy.chunk_decay_override = float(decay)


def _chunk(value: Any) -> np.ndarray:
    """A chunk output (tensor or array, (1, H, A) or (H, A)) -> (H, A) float32."""
    arr = value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
    arr = np.asarray(arr, dtype=np.float32)
    return arr.reshape(arr.shape[-2], arr.shape[-1])


def _finish(action: np.ndarray, discrete: tuple[tuple[int, float, float], ...]) -> np.ndarray:
    for dim, lo, hi in discrete:
        action[dim] = hi if action[dim] >= 0.5 * (lo + hi) else lo
    return action
