"""``mrest run``: deploy a trained policy in the real-time multi-rate runtime.

    mrest run --checkpoint C --robot sim --duration 60 --out DIR
    mrest run --checkpoint C --robot replay --data D --episode 0 --duration 10 --out DIR

Shows a live status line; writes ``DIR/metrics.json`` (per stage achieved rate, latency and
lateness percentiles, deadline misses; per action the staleness of every input; watchdog trip)
and ``DIR/timeline.png``; ``--rerun RUN.rrd`` also writes a Rerun recording of every sample,
every tick (with the staleness of each input it read) and every sent action
(:mod:`mrest.runtime.recording`: kept in memory during the run and written after it, so it does
not perturb the timing). Exit code 0 on a clean run, 1 when the watchdog tripped (the robot
held position), 130 on Ctrl-C (outputs are still written).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from typing import Any

from mrest.cli import UserError
from mrest.runtime.commands.options import add_precision_arguments, check_scheduling
from mrest.streams import parse_stage_values


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a policy in real time on a (simulated) robot")
    p.add_argument("--checkpoint", required=True, help="checkpoint directory (mrest train)")
    p.add_argument("--robot", choices=("sim", "replay"), default="sim",
                   help="sim: the checkpoint's suite (MT-Coarse or MT-Precise) in real time; "
                        "replay: a recorded episode, open loop")
    p.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--rerun", default=None, metavar="OUT.rrd",
                   help="also write a Rerun recording of the run: samples at their capture "
                        "times, stage ticks with the staleness of every input, sent actions "
                        "(held in memory, written after the run; pip install 'mrest[rerun]')")
    p.add_argument("--rate", action="append", default=[], metavar="STAGE=HZ",
                   help="override a stage rate, e.g. --rate fast=200 (repeatable)")
    p.add_argument("--instruction", default=None,
                   help="language instruction (default: the sim episode's / recorded one)")
    p.add_argument("--seed", type=int, default=0, help="sim episode seed")
    p.add_argument("--data", default=None, help="--robot replay: dataset path")
    p.add_argument("--episode", type=int, default=0, help="--robot replay: episode index")
    p.add_argument("--vlm-path", default=None, help="where the VLM weights are (hf-clip)")
    p.add_argument("--chunk-decay", type=float, default=None, metavar="K",
                   help="blend the policy's action chunks with this temporal-ensembling decay "
                        "instead of its config's (as mrest eval --chunk-decay)")
    p.add_argument("--intra-op-threads", type=int, default=1,
                   help="torch threads per stage thread (default 1)")
    p.add_argument("--stale-consumer-periods", type=float, default=3.0, metavar="N",
                   help="watchdog: a stream whose newest sample is older than N periods of the "
                        "fastest stage reading it trips (default 3: force-torque read at 75 Hz "
                        "may be 40 ms old)")
    p.add_argument("--stale-periods", type=float, default=3.0, metavar="N",
                   help="watchdog: ... but never sooner than N of the stream's own periods "
                        "(default 3)")
    p.add_argument("--stale-limit-ms", action="append", default=[], metavar="STREAM=MS",
                   help="watchdog: set one stream's staleness limit outright, e.g. "
                        "force_torque=60 (repeatable)")
    p.add_argument("--max-misses", type=int, default=5,
                   help="watchdog: this many missed deadlines in a row trip (default 5)")
    # auto: bf16 only where the hardware computes it natively (2x faster slow and mid stages
    # on CPUs with AMX / AVX512-bf16), else fp32, the arithmetic of training and evaluation
    add_precision_arguments(p, default="auto")
    p.set_defaults(func=run)


def parse_rates(items: list[str]) -> dict[str, float]:
    return parse_stage_values(items, "--rate", "STAGE=HZ with HZ a finite number > 0, e.g. "
                              "fast=200", lambda hz: math.isfinite(hz) and hz > 0)


def check_streams(policy: Any, robot: Any) -> None:
    """Every stream a stage reads must come from the robot with the trained shape and dtype."""
    for st in policy.stages:
        for s in st.streams:
            want = policy.streams[s]
            have = robot.stream_specs.get(s)
            if have is None:
                raise UserError(f"the policy's {st.name!r} stage reads stream {s!r}, which the "
                                f"robot does not publish (it has {sorted(robot.stream_specs)})")
            if (have.shape, have.dtype) != (want.shape, want.dtype):
                raise UserError(f"stream {s!r}: the robot publishes {have.shape} {have.dtype}, "
                                f"the policy was trained on {want.shape} {want.dtype}")


SIM_PRIORITY_ABOVE_FAST = 10
"""SCHED_FIFO levels the simulated robot's threads run above the fast loop."""


def make_robot(args: argparse.Namespace, policy: Any) -> Any:
    if args.robot == "replay":
        if not args.data:
            raise UserError("--robot replay needs --data DATASET (and --episode I)")
        from mrest.runtime.robots.replay import ReplayRobot

        try:
            return ReplayRobot.from_dataset(args.data, args.episode, loop=True)
        except (IndexError, FileNotFoundError, ValueError) as e:
            raise UserError(str(e)) from e
    from mrest.runtime.robots.sim import SIM_SUITES, SimRobot

    suite = (getattr(policy, "checkpoint_document", None) or {}).get("suite", {})
    name = suite.get("suite") or suite.get("name")
    if name not in (None, *SIM_SUITES):
        raise UserError(f"--robot sim runs {', '.join(SIM_SUITES)}, but this checkpoint was "
                        f"trained on suite {name!r}; use --robot replay --data DATASET for it")
    # The simulated sensors run above the fast loop, as hardware would; --rt-priority 0 asks
    # for normal scheduling everywhere.
    sim_priority = min(99, args.rt_priority + SIM_PRIORITY_ABOVE_FAST) if args.rt_priority else 0
    return SimRobot.for_policy(policy, suite=suite, seed=args.seed,
                               max_duration_s=args.duration + 5.0, rt_priority=sim_priority)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration must be a finite number > 0, got {args.duration}")
    if args.intra_op_threads < 1:
        raise UserError(f"--intra-op-threads must be >= 1, got {args.intra_op_threads}")
    if args.episode < 0:
        raise UserError(f"--episode must be >= 0, got {args.episode}")
    rates = parse_rates(args.rate)
    stale_limits = parse_stage_values(args.stale_limit_ms, "--stale-limit-ms",
                                      "STREAM=MS with MS > 0, e.g. force_torque=60",
                                      lambda ms: math.isfinite(ms) and ms > 0)
    check_scheduling(args)
    from mrest.outputs import check_output_dir, check_output_file

    check_output_dir(args.out, "run")
    if args.rerun is not None:
        check_output_file(args.rerun, "--rerun", suffixes=(".rrd",))
        from mrest.viz.rerun_log import require_rerun

        require_rerun()  # a missing extra fails now, not after the run
    from mrest.checkpoints.store import CheckpointError, load_policy
    from mrest.runtime.executor import Executor, ExecutorConfig
    from mrest.runtime.plot import plot_run_timeline

    try:
        policy = load_policy(args.checkpoint, vlm_path=args.vlm_path)
    except (CheckpointError, FileNotFoundError) as e:
        raise UserError(str(e)) from e
    if args.chunk_decay is not None:
        from mrest.chunks import set_chunk_decay

        set_chunk_decay(policy, args.chunk_decay)
    robot = make_robot(args, policy)
    check_streams(policy, robot)
    robot.prepare()  # builds the sim episode, which draws the instruction
    instruction = args.instruction or getattr(robot, "instruction", "") or ""
    if not instruction:
        raise UserError("no instruction: pass --instruction TEXT")
    unknown = set(rates) - {s.name for s in policy.stages}
    if unknown:
        raise UserError(f"--rate for unknown stages {sorted(unknown)}; the policy has "
                        f"{[s.name for s in policy.stages]}")
    for flag, v in (("--stale-periods", args.stale_periods),
                    ("--stale-consumer-periods", args.stale_consumer_periods)):
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"{flag} must be a finite number > 0, got {v}")
    if args.max_misses < 1:
        raise UserError(f"--max-misses must be >= 1, got {args.max_misses}")
    read = {s for st in policy.stages for s in st.streams}
    unknown = set(stale_limits) - read
    if unknown:
        raise UserError(f"--stale-limit-ms for streams no stage reads: {sorted(unknown)} "
                        f"(the policy reads {sorted(read)})")
    from mrest.runtime.precision import PrecisionConfig, cpu_bf16_support
    from mrest.runtime.watchdog import WatchdogConfig

    if args.precision == "bf16" and not cpu_bf16_support()["native_bf16"]:
        print("mrest run: this CPU has no native bf16 (amx_bf16 / avx512_bf16): bf16 is "
              "emulated and may be slower than fp32", file=sys.stderr)
    wd = WatchdogConfig(stale_periods=args.stale_periods,
                        stale_consumer_periods=args.stale_consumer_periods,
                        stale_limits_ms=stale_limits, max_consecutive_misses=args.max_misses)
    cfg = ExecutorConfig(rates_hz=rates, intra_op_threads=args.intra_op_threads, watchdog=wd,
                         precision=PrecisionConfig(args.precision,
                                                   channels_last=args.channels_last),
                         gil_switch_interval_s=args.gil_switch_interval_ms / 1e3,
                         action_rt_priority=args.rt_priority,
                         background_nice=args.background_nice)
    from mrest.runtime.recording import RunTap

    tap = RunTap() if args.rerun is not None else None
    ex = Executor(policy, robot, cfg, instruction=instruction, tap=tap)
    from mrest.outputs import claim_output_dir

    out = claim_output_dir(args.out, "run")
    for warning in ex.rate_warnings:
        print(f"mrest run: warning: {warning}", file=sys.stderr)
    print(f"mrest run: {args.robot} robot, {args.duration:g} s, instruction {instruction!r}; "
          f"stages " + ", ".join(f"{s.name} {s.rate_hz:g} Hz" for s in ex.stages)
          + f"; {ex.policy.config.precision}"
          + (" (auto: " + ex.policy.reason + ") " if args.precision == "auto" else " ")
          + "/".join(ex.policy.managed or ("no stage",)),
          file=sys.stderr)
    tty = sys.stderr.isatty()
    last_line = [-1e9]

    def status(t_s: float, e: Executor) -> None:
        line = e.status_line(t_s)
        if tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif t_s - last_line[0] >= 5.0:  # a line every 5 s when logging to a file
            last_line[0] = t_s
            print(line, file=sys.stderr, flush=True)

    result = ex.run(args.duration, on_status=status)  # SIGINT and SIGTERM stop it cleanly
    terminated = ex.stop_signal == signal.SIGTERM
    if tty:
        print(file=sys.stderr)
    summary = result.summary(per_action=True)
    summary["instruction"] = instruction
    summary["robot"] = args.robot
    summary["checkpoint"] = str(args.checkpoint)
    summary["stage_chain"] = {"trained": [s.to_dict() for s in policy.stages],
                              "deployed": [s.to_dict() for s in ex.stages],
                              "rate_overrides_hz": rates, "warnings": ex.rate_warnings}
    (out / "metrics.json").write_text(json.dumps(summary))
    plot_run_timeline(summary, out / "timeline.png")
    print(ex.status_line(result.duration_s), file=sys.stderr)
    print(f"wrote {out / 'metrics.json'} and {out / 'timeline.png'}", file=sys.stderr)
    if tap is not None:
        from mrest.runtime.recording import write_run_rrd

        got = write_run_rrd(args.rerun, tap, result.metrics.records, ex.stages,
                            robot.stream_specs, {"instruction": instruction,
                                                 "robot": args.robot,
                                                 "checkpoint": str(args.checkpoint)})
        dropped = f" ({sum(got['dropped'].values())} samples dropped: memory cap)" \
            if got["dropped"] else ""
        print(f"wrote {args.rerun}: {sum(got['streams'].values())} samples, "
              f"{sum(got['stages'].values())} ticks, {got['actions']} actions{dropped}",
              file=sys.stderr)
    if result.interrupted:
        how = "terminated (SIGTERM)" if terminated else "interrupted"
        print(f"mrest run: {how}; robot stopped cleanly", file=sys.stderr)
        return 143 if terminated else 130
    if result.trip is not None:
        print(f"mrest run: watchdog tripped, robot held position: {result.trip.detail}",
              file=sys.stderr)
        return 1
    return 0
