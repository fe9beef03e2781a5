"""OS scheduling helpers for the real-time threads (no torch import: the sim process uses them).

Linux gives every thread its own scheduling policy and niceness, so these act on the calling
thread only; where the OS refuses (no CAP_SYS_NICE, no rtprio limit, not Linux) they report it
and the caller runs on at normal priority.
"""

from __future__ import annotations

import contextlib
import gc
import os
import threading
from collections.abc import Iterator


def realtime_thread(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at ``priority``; False where not permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0 = this thread
        return True
    except (AttributeError, OSError):  # not Linux, or no CAP_SYS_NICE / rtprio limit
        return False


def lower_thread_priority(by: int) -> None:
    """Raise the calling thread's niceness by ``by`` (Linux threads have their own)."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + by)
    except (AttributeError, OSError):  # not Linux, or not permitted: run at normal priority
        pass


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Move everything allocated so far out of the cyclic collector's view while inside.

    A full (generation 2) collection walks every tracked object while holding the GIL: with
    torch, transformers and MuJoCo loaded that was 17-54 ms here, long enough to stall every
    thread of a real-time process past a 12 ms sensor limit. Objects that exist before the
    real-time part starts live for the whole run, so freezing them loses nothing; what the run
    allocates is still collected (young generations, cheap).
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
