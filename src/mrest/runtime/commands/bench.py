"""``mrest bench runtime --json PATH``: the multi-rate runtime against a synchronous loop."""

from __future__ import annotations

import argparse


def add_runtime_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the runtime benchmark (shared by the CLI and ``benchmarks/runtime.py``)."""
    p.add_argument("--json", default=None, help="write the result JSON here (also printed)")
    p.add_argument("--duration", type=float, default=10.0,
                   help="seconds of each mode, multi-rate then synchronous (default 10)")
    p.add_argument("--fast-hz", type=float, default=200.0, help="fast stage rate (default 200)")
    p.add_argument("--mid-hz", type=float, default=20.0, help="mid stage rate (default 20)")
    p.add_argument("--slow-hz", type=float, default=5.0, help="slow stage rate (default 5)")
    p.add_argument("--image-size", type=int, default=224, help="camera side (default 224)")
    p.add_argument("--intra-op-threads", type=int, default=1,
                   help="torch threads per stage thread (default 1)")
    p.add_argument("--sync-threads", type=int, default=0,
                   help="torch threads of the synchronous loop (default 0 = every core)")
    add_precision_arguments(p, default="auto")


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


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (runtime: multi-rate vs synchronous loop)")
    which = p.add_subparsers(dest="bench", metavar="BENCH")
    r = which.add_parser("runtime", help="multi-rate runtime vs synchronous loop, same policy "
                                         "(paper-sized models, random weights), JSON out")
    add_runtime_arguments(r)
    r.set_defaults(func=_runtime)
    p.set_defaults(func=lambda args: p.print_help() or 0)


def _runtime(args: argparse.Namespace) -> int:
    from mrest.runtime.bench import run_cli

    return run_cli(args)
