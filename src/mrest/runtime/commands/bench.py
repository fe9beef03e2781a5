"""``mrest bench runtime --json PATH``: the multi-rate runtime against a synchronous loop.

The benchmark itself is :mod:`mrest.runtime.bench`; :func:`main` is its stand-alone entry
(``benchmarks/runtime.py``), :func:`run_cli` what both entries run.
"""

from __future__ import annotations

import argparse
import json
import math

from mrest.errors import UserError
from mrest.runtime.commands.options import add_precision_arguments, check_scheduling


def add_runtime_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the runtime benchmark (shared by the CLI and ``benchmarks/runtime.py``)."""
    p.add_argument("--json", default=None, help="write the result JSON here (also printed)")
    p.add_argument("--duration", type=float, default=10.0,
                   help="seconds of each mode, multi-rate then synchronous (default 10)")
    p.add_argument("--fast-hz", type=float, default=200.0, help="fast stage rate (default 200)")
    p.add_argument("--mid-hz", type=float, default=None,
                   help="mid stage rate (default: MT-Coarse's mid stage, 20)")
    p.add_argument("--slow-hz", type=float, default=None,
                   help="slow stage rate (default: MT-Coarse's slow stage, 5)")
    p.add_argument("--image-size", type=int, default=224, help="camera side (default 224)")
    p.add_argument("--intra-op-threads", type=int, default=1,
                   help="torch threads per stage thread (default 1)")
    p.add_argument("--sync-threads", type=int, default=0,
                   help="torch threads of the synchronous loop (default 0 = every core)")
    add_precision_arguments(p, default="auto")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (runtime: multi-rate vs synchronous loop)")
    which = p.add_subparsers(dest="bench", metavar="BENCH")
    r = which.add_parser("runtime", help="multi-rate runtime vs synchronous loop, same policy "
                                         "(paper-sized models, random weights), JSON out")
    add_runtime_arguments(r)
    r.set_defaults(func=_runtime)
    p.set_defaults(func=lambda args: p.print_help() or 0)


def _runtime(args: argparse.Namespace) -> int:
    return run_cli(args)


def main(argv: list[str] | None = None) -> int:
    from mrest.runtime import bench

    p = argparse.ArgumentParser(description=bench.__doc__.splitlines()[0])
    add_runtime_arguments(p)
    return run_cli(p.parse_args(argv))


def run_cli(args: argparse.Namespace) -> int:
    for flag in ("duration", "fast_hz", "mid_hz", "slow_hz"):
        v = getattr(args, flag)
        if v is None and flag in ("mid_hz", "slow_hz"):
            continue  # the suite's rate (BenchConfig's default)
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"--{flag.replace('_', '-')} must be a finite number > 0, got {v}")
    for flag, v, low in (("--image-size", args.image_size, 32),
                         ("--intra-op-threads", args.intra_op_threads, 1),
                         ("--sync-threads", args.sync_threads, 0)):
        if v < low:
            raise UserError(f"{flag} must be >= {low}, got {v}")

    check_scheduling(args)
    if args.json:
        from mrest.outputs import check_output_file

        check_output_file(args.json, "--json", make_parent=True)
    from mrest.runtime.bench import BenchConfig, run_benchmark

    rates = {k: getattr(args, k) for k in ("mid_hz", "slow_hz") if getattr(args, k) is not None}
    cfg = BenchConfig(duration_s=args.duration, fast_hz=args.fast_hz, **rates,
                      image_size=args.image_size,
                      intra_op_threads=args.intra_op_threads,
                      background_nice=args.background_nice, sync_threads=args.sync_threads,
                      precision=args.precision, channels_last=args.channels_last,
                      gil_switch_interval_s=args.gil_switch_interval_ms / 1e3,
                      action_rt_priority=args.rt_priority)
    out = run_benchmark(cfg)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0
