"""Fast-loop lateness under scheduling variants: the multi-rate mode of the runtime benchmark
only, variants interleaved in one process on one policy, so load drifts hit them alike.

    python benchmarks/runtime_lateness.py [--precision bf16] [--duration 8] [--rounds 3]
        [--variants 0:5,0:0.5,0:0.2,10:5,10:0.5,10:0.2]

A variant is ``RT_PRIORITY:SWITCH_MS`` (SCHED_FIFO priority of the fast thread, 0 = normal;
``sys.setswitchinterval`` in ms). Prints one JSON line per run, then a JSON summary with the
median fast-loop p99 lateness of every variant.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from dataclasses import replace

import torch

from mrest.runtime.bench import BenchConfig, BenchPolicy, _warmup, precision_config, run_multirate
from mrest.runtime.precision import with_precision


def parse_variants(text: str) -> list[tuple[int, float]]:
    out = []
    for item in text.split(","):
        rt, ms = item.split(":")
        out.append((int(rt), float(ms)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto")
    ap.add_argument("--duration", type=float, default=8.0, help="seconds per run")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variants", default="0:5,0:0.5,0:0.2,10:5,10:0.5,10:0.2")
    args = ap.parse_args()
    cfg = BenchConfig(duration_s=args.duration, precision=args.precision)
    torch.manual_seed(0)
    policy = with_precision(BenchPolicy(cfg), precision_config(cfg))
    torch.set_num_threads(cfg.intra_op_threads)
    _warmup(policy, cfg.warmup_iters)
    p99: dict[str, list[float]] = {}
    for rnd in range(args.rounds):
        for rt, ms in parse_variants(args.variants):
            load = os.getloadavg()[0]
            run = replace(cfg, action_rt_priority=rt, gil_switch_interval_s=ms / 1e3)
            st = run_multirate(policy, run)["stages"]
            late = st["fast"]["lateness_ms"]
            key = f"rt={rt} switch={ms:g}ms"
            p99.setdefault(key, []).append(late["p99"])
            print(json.dumps({"variant": key, "round": rnd, "load1_before": round(load, 2),
                              "fast_hz": st["fast"]["achieved_hz"], "lateness_ms": late,
                              "mid_hz": st["mid"]["achieved_hz"],
                              "slow_hz": st["slow"]["achieved_hz"]}), flush=True)
    print(json.dumps({"benchmark": "runtime_lateness", "precision": policy.config.precision,
                      "median_fast_p99_ms": {k: statistics.median(v) for k, v in p99.items()},
                      "loadavg_after": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
