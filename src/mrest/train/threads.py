"""``train.num_threads=0``: as many torch intra-op threads as there are idle cores, re-checked.

On the 2-core box a second thread makes a training step 1.45x faster when the other core is
idle, and several times slower when another process holds it (OpenMP workers spin at every
barrier waiting for a core). So the thread count follows what the other processes use: the
machine's busy CPU time over the last interval (``/proc/stat``) less this process's own
(``time.process_time``), in cores; the rest are ours. It is re-checked every ``interval_s``,
since the box's other jobs come and go. Where ``/proc/stat`` does not exist, the 1-minute load
average less this process's running threads stands in (it lags by about a minute).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import torch

CpuSample = tuple[float, float, float]
"""(wall seconds, busy CPU seconds of the whole machine, CPU seconds of this process)."""


def machine_busy_s() -> float | None:
    """Busy CPU seconds of all cores since boot (``/proc/stat``; None where there is none).
    Busy is everything but idle and iowait; steal counts as busy (a core we cannot have)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    ticks = [int(v) for v in fields[1:]]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
    return (sum(ticks[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def sample_cpu() -> CpuSample | None:
    busy = machine_busy_s()
    return None if busy is None else (time.monotonic(), busy, time.process_time())


def idle_cores(others: float, cpus: int) -> int:
    """Cores that ``others`` (cores' worth of CPU used by other processes) leave free, rounded,
    at least 1 and at most ``cpus``."""
    return max(1, min(cpus, int(cpus - max(0.0, others) + 0.5)))


class AdaptiveThreads:
    """Sets torch's intra-op thread count to the idle cores, now and on :meth:`update`."""

    def __init__(self, interval_s: float = 30.0, cpus: int | None = None,
                 sample: Callable[[], CpuSample | None] = sample_cpu,
                 loadavg: Callable[[], tuple[float, float, float]] = os.getloadavg,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, first_window_s: float = 0.25):
        self.interval_s, self.cpus = interval_s, cpus or os.cpu_count() or 1
        self._sample, self._loadavg, self._clock, self._sleep = sample, loadavg, clock, sleep
        self._first_window_s = first_window_s
        self._last: CpuSample | None = None
        self._next = -float("inf")
        self.threads = 0
        self._before = torch.get_num_threads()
        self.changes: list[int] = []
        """Every thread count set, in order (the run's log reports them)."""

    def update(self) -> int:
        """Re-check if ``interval_s`` has passed since the last check; returns the count."""
        now = self._clock()
        if now < self._next:
            return self.threads
        self._next = now + self.interval_s
        if self._last is None:  # a first, short window to see what the others use
            self._last = self._sample()
            if self._last is not None:
                self._sleep(self._first_window_s)
        want = idle_cores(self._others(), self.cpus)
        if want != self.threads:
            torch.set_num_threads(want)
            self.threads = want
            self.changes.append(want)
        return self.threads

    def restore(self) -> None:
        """Give the process back the thread count it had before (training is one call of a
        longer program: a notebook, the quickstart's evaluation after it)."""
        torch.set_num_threads(self._before)

    def _others(self) -> float:
        """Cores' worth of CPU the other processes used since the last check."""
        now = self._sample()
        if now is None or self._last is None:  # no /proc/stat: the 1-minute load average
            return self._loadavg()[0] - self.threads  # less our own running threads
        last, self._last = self._last, now
        wall = now[0] - last[0]
        return ((now[1] - last[1]) - (now[2] - last[2])) / wall if wall > 0 else 0.0
