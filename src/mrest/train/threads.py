"""``train.num_threads=0``: as many torch intra-op threads as there are idle cores, re-checked.

On the 2-core box a second thread makes a training step 1.45x faster when the other core is
idle, and several times slower when another process holds it (OpenMP workers spin at every
barrier waiting for a core). So the thread count follows the load: the 1-minute load average,
less what this process itself contributes (its own threads while it trains), says how many
cores others use; the rest are ours. It is re-checked every ``interval_s``, since the load
average lags by about a minute and the box's other jobs come and go.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import torch


def idle_cores(load: float, own: int, cpus: int) -> int:
    """Cores not used by others: ``cpus`` minus the load that is not this process's ``own``
    running threads, rounded, at least 1 and at most ``cpus``."""
    others = max(0.0, load - own)
    return max(1, min(cpus, int(cpus - others + 0.5)))


class AdaptiveThreads:
    """Sets torch's intra-op thread count to :func:`idle_cores`, now and on :meth:`update`."""

    def __init__(self, interval_s: float = 30.0, cpus: int | None = None,
                 loadavg: Callable[[], tuple[float, float, float]] = os.getloadavg,
                 clock: Callable[[], float] = time.monotonic):
        self.interval_s, self.cpus = interval_s, cpus or os.cpu_count() or 1
        self._loadavg, self._clock = loadavg, clock
        self.threads = 0  # this process adds nothing to the load before it starts training
        self._checked = -float("inf")
        self.changes: list[int] = []
        """Every thread count set, in order (the run's log reports them)."""

    def update(self) -> int:
        """Re-check the load if ``interval_s`` has passed; returns the thread count in use."""
        now = self._clock()
        if now - self._checked < self.interval_s:
            return self.threads
        self._checked = now
        want = idle_cores(self._loadavg()[0], self.threads, self.cpus)
        if want != self.threads:
            torch.set_num_threads(want)
            self.threads = want
            self.changes.append(want)
        return self.threads
