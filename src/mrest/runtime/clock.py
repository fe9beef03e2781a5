"""Clocks: the wall clock of the real-time runtime and a virtual clock for deterministic tests.

Both count integer nanoseconds from the start of a run (the same time base as stream capture
times), so the schedule rule reads identically on either.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

SPIN_NS = 250_000
"""Wall clock: sleep until this long before a deadline, then busy-wait. The OS oversleeps by
about 0.1 ms (more under load); measured here beside a ViT thread, a plain sleep gave a median
lateness of 0.11-0.14 ms, sleep-then-spin 0.001 ms. The spin costs at most 5% of a core at
200 Hz and holds the GIL only briefly (other stages are inside torch kernels, GIL released)."""


class Clock(Protocol):
    """Time in int64 nanoseconds from the run start."""

    def now_ns(self) -> int:
        """Current time."""
        ...

    def sleep_until(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        """Block until ``now_ns() >= t_ns``; return False if ``stop`` was set first."""
        ...


class WallClock:
    """Monotonic wall clock, zero at construction (or at :meth:`restart`)."""

    def __init__(self) -> None:
        self._t0 = time.monotonic_ns()

    def restart(self) -> None:
        self._t0 = time.monotonic_ns()

    @property
    def origin_ns(self) -> int:
        """``time.monotonic_ns()`` at time zero; system-wide, so other processes can share it."""
        return self._t0

    def now_ns(self) -> int:
        return time.monotonic_ns() - self._t0

    def sleep_until(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        return sleep_until_monotonic(self._t0 + t_ns, stop)


def sleep_until_monotonic(deadline_ns: int, stop: threading.Event | None = None) -> bool:
    """Block until ``time.monotonic_ns() >= deadline_ns``: sleep, then busy-wait the last
    ``SPIN_NS``; False if ``stop`` was set first."""
    while True:
        if stop is not None and stop.is_set():
            return False
        remaining = deadline_ns - time.monotonic_ns()
        if remaining <= 0:
            return True
        if remaining > SPIN_NS:
            # Cap each nap so a stop request is seen within 50 ms.
            time.sleep(min(remaining - SPIN_NS, 50_000_000) / 1e9)
        # else: busy-wait for the last stretch


class VirtualClock:
    """A clock that moves only when told to; ``sleep_until`` jumps straight to the deadline.

    Single-threaded drivers advance it explicitly with :meth:`advance_to`.
    """

    def __init__(self, t_ns: int = 0) -> None:
        self._t = int(t_ns)

    def now_ns(self) -> int:
        return self._t

    def advance_to(self, t_ns: int) -> None:
        if t_ns < self._t:
            raise ValueError(f"virtual clock cannot go back ({self._t} ns -> {t_ns} ns)")
        self._t = int(t_ns)

    def sleep_until(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        if stop is not None and stop.is_set():
            return False
        if t_ns > self._t:
            self._t = int(t_ns)
        return True
