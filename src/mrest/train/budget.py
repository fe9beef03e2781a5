"""``train.time_budget_s``: as many steps as fit a wall-clock budget.

A run with a budget times its own steps in windows of :data:`WINDOW_STEPS` (after the first
few, which are slower) and plans its step count from the latest window's rate: what fits in
the budget that is left, at most the configured ``epochs``. It re-plans after every window,
since the rate drifts (the thread count settles, another job starts or ends, a shared host's
neighbours come and go: 8.5 to 14 steps/s within one run on a 2-core box). The learning-rate
schedule follows the plan (``mrest.train.optim.WarmupCosine``): the first plan sizes the
warm-up in proportion, and every later one moves the cosine's horizon with the learning rate
continuous, so a shorter run still anneals to zero instead of stopping half-way down. The
plan is part of the resume state: a resumed run finishes the planned steps, however long
the restart took.

The budget counts from the start of ``train()``, so the feature cache and the keypoint scenes
it builds first come out of it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SKIP_STEPS = 10
"""Steps of this process left untimed before the first window (the first ones are slower)."""
WINDOW_STEPS = 200
"""Steps per timing window (about 15 s of the cpu preset on a 2-core box)."""
SAFETY = 0.97
"""Fraction of the remaining budget planned for: epoch ends (a shuffle, a checkpoint) and
the rate's drift take the rest."""


def plan_steps(upper: int, done: int, steps_per_s: float, elapsed_s: float,
               budget_s: float, safety: float = SAFETY) -> int:
    """Total steps that fit: ``done`` plus what the remaining budget holds at ``steps_per_s``,
    between ``done`` and ``upper``."""
    left_s = max(0.0, budget_s - elapsed_s) * safety
    return int(max(done, min(upper, done + math.floor(steps_per_s * left_s))))


@dataclass
class StepBudget:
    """Times one process's steps in windows and holds the plan.

    Per step: :meth:`window_ended`; where it is True, :meth:`propose` (rank 0's plan is the
    one every rank takes) and :meth:`accept`."""

    budget_s: float
    """The wall-clock budget of the whole ``train()`` call, in seconds."""
    started_s: float
    """``time.perf_counter()`` when ``train()`` began."""
    upper: int
    """The configured step count (``epochs`` x steps per epoch): the plan never exceeds it."""
    first_step: int
    """The step this process started from (0, or the resumed step)."""
    planned: int | None = None
    """The latest plan."""
    plans: int = 0
    """Plans made (the first and every change since)."""
    steps_per_s: float = 0.0
    """The rate measured in the latest window."""
    _window: tuple[int, float] | None = None

    def window_ended(self, step: int, now_s: float) -> bool:
        """After every step (``step`` = steps done so far): True where a window ends."""
        if self._window is None:
            if step == self.first_step + SKIP_STEPS:
                self._window = (step, now_s)
            return False
        start, t0 = self._window
        if step < start + WINDOW_STEPS:
            return False
        self.steps_per_s = (step - start) / max(1e-9, now_s - t0)
        self._window = (step, now_s)
        return True

    def propose(self, step: int, now_s: float) -> int:
        """The plan at the latest window's rate."""
        return plan_steps(self.upper, step, self.steps_per_s, now_s - self.started_s,
                          self.budget_s)

    def accept(self, plan: int) -> bool:
        """Take ``plan``; True if it differs from the one before (or is the first)."""
        changed = plan != self.planned
        self.planned = plan
        self.plans += int(changed)
        return changed
