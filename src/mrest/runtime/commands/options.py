"""Command-line options shared by ``mrest run`` and ``mrest bench runtime``: precision and
scheduling (``--precision``, ``--channels-last``, ``--gil-switch-interval-ms``, ``--rt-priority``,
``--background-nice``), and their checks."""

from __future__ import annotations

import argparse
import math

from mrest.errors import UserError

DEFAULT_RT_PRIORITY = 10
"""SCHED_FIFO priority the CLI asks for the fast loop unless told otherwise."""


def add_precision_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """``--precision``, ``--channels-last``, ``--gil-switch-interval-ms``, ``--rt-priority``
    and ``--background-nice`` (shared by ``mrest bench runtime`` and ``mrest run``)."""
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"), default=default,
                   help="slow and mid stages: fp32, or bf16 weights and compute with fp32 "
                        "outputs, or auto: bf16 only where the CPU computes it natively "
                        "(amx_bf16 / avx512_bf16) or on a CUDA device with bf16, else fp32 "
                        f"(fast head always fp32; default {default}; the choice and the CPU "
                        "are recorded in the metrics)")
    p.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=True,
                   help="channels_last conv weights in the slow and mid stages (default on)")
    p.add_argument("--gil-switch-interval-ms", type=float, default=0.5,
                   help="sys.setswitchinterval while running, ms (default 0.5; Python's is 5)")
    # on by default, as robot control frameworks do: the fast loop sleeps most of each period
    # (a few % of a core), and only real-time scheduling wakes it on time beside two busy models
    p.add_argument("--rt-priority", type=int, default=DEFAULT_RT_PRIORITY, metavar="N",
                   help="SCHED_FIFO priority 1-99 for the fast (action) loop thread, 0 = normal "
                        f"scheduling (default {DEFAULT_RT_PRIORITY}; needs CAP_SYS_NICE or an "
                        "rtprio limit, else the run goes on at normal priority and the metrics "
                        "say so)")
    p.add_argument("--background-nice", type=int, default=0, metavar="N",
                   help="niceness added to every stage thread but the fast one, so the fast "
                        "loop (and a simulated robot) get the CPU first (default 0)")


def check_scheduling(args: argparse.Namespace) -> None:
    """--gil-switch-interval-ms > 0, --rt-priority in 0..99, --background-nice 0..19 (bench
    and run)."""
    if not (math.isfinite(args.gil_switch_interval_ms) and args.gil_switch_interval_ms > 0):
        raise UserError(f"--gil-switch-interval-ms must be > 0, got {args.gil_switch_interval_ms}")
    if not 0 <= args.rt_priority <= 99:
        raise UserError(f"--rt-priority must be 0 (off) or 1-99, got {args.rt_priority}")
    if not 0 <= args.background_nice <= 19:
        raise UserError(f"--background-nice must be in 0..19, got {args.background_nice}")
