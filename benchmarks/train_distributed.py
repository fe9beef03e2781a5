"""Training samples per second: 1 process against 2 data-parallel processes (torchrun, gloo).

Each arm is ``torchrun --standalone --nproc_per_node P -m mrest train`` on the same dataset and
config (``cpu`` preset, the global batch ``train.batch_size`` the same for both), with the
machine's cores shared out: ``1xT`` is one process of T intra-op threads, ``2xT/2`` two
processes of T/2 threads each (T = ``--threads``, default all cores), and ``1xT/2`` one process
alone on the threads each of those has. Arms run one after another, alternating, ``--repeats``
times, so that all see the same machine load; the feature cache is built once beforehand and
shared (``train.cache_dir``), and what each run reports is the samples per second of its last
epoch (batch assembly + forward + backward + allreduce + AdamW, as ``mrest train`` prints).
Prints JSON with the median of each arm, the ratio of 2 processes to 1 with the same threads
each (``ratio_2proc_vs_1proc``, the analogue of 2 GPUs against 1) and the ratio on the same
cores (2 processes against 1 process of twice the threads).

    nice -n 10 .venv/bin/python benchmarks/train_distributed.py [--data DIR] [--steps 8]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def synthetic_coarse_like(path: Path, episodes: int) -> Path:
    from mrest.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(path, episodes=episodes, seconds=3.0, image_hw=(96, 96))


def run_arm(procs: int, threads: int, data: Path, out: Path, sets: list[str]) -> dict:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           str(procs), "-m", "mrest", "train", "--data", str(data), "--preset", "cpu",
           "--out", str(out), "--no-resume", "--set", f"train.num_threads={threads}"]
    for s in sets:
        cmd += ["--set", s]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"arm {procs}x{threads} failed:\n{res.stdout[-2000:]}\n"
                         f"{res.stderr[-2000:]}")
    summary = [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]
    if len(summary) != 1:
        raise SystemExit(f"arm {procs}x{threads}: expected one summary line (rank 0), got "
                         f"{len(summary)}")
    return {"samples_per_s": summary[0]["samples_per_s"], "wall_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="dataset (default: synthetic, MT-Coarse-like)")
    ap.add_argument("--episodes", type=int, default=6, help="synthetic episodes to write")
    ap.add_argument("--steps", type=int, default=8, help="steps per epoch (2 epochs a run)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2,
                    help="cores to share out (even)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    t = max(2, args.threads - args.threads % 2)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data) if args.data else synthetic_coarse_like(Path(tmp) / "ds",
                                                                        args.episodes)
        sets = [f"train.cache_dir={tmp}/cache", "train.epochs=2",
                f"train.steps_per_epoch={args.steps}", *args.overrides]
        t0 = time.perf_counter()  # the feature cache (and VLM build check), once, not timed
        run_arm(1, t, data, Path(tmp) / "warm", [*sets, "train.epochs=0"])
        warm_s = time.perf_counter() - t0
        arms = {f"1x{t}": (1, t), f"2x{t // 2}": (2, t // 2), f"1x{t // 2}": (1, t // 2)}
        runs: dict[str, list[dict]] = {k: [] for k in arms}
        for r in range(args.repeats):
            for name, (procs, threads) in arms.items():
                runs[name].append(run_arm(procs, threads, data, Path(tmp) / f"{name}-{r}",
                                          sets))
    med = {k: statistics.median(x["samples_per_s"] for x in v) for k, v in runs.items()}
    from mrest.configs import apply_overrides, preset

    cfg = apply_overrides(preset("cpu"), args.overrides)
    print(json.dumps({
        "benchmark": "train_distributed", "preset": "cpu",
        "backend": "nccl (CUDA)" if cfg.train.device.startswith("cuda") else "gloo (CPU)",
        "global_batch_size": cfg.train.batch_size, "cores_shared_out": t,
        "cpu_count": os.cpu_count(), "data": str(args.data or "synthetic MT-Coarse-like"),
        "steps_per_epoch": args.steps, "epochs": 2, "cache_build_s": round(warm_s, 1),
        "arms": {k: {"procs": arms[k][0], "threads_each": arms[k][1],
                     "samples_per_s": [x["samples_per_s"] for x in v],
                     "median_samples_per_s": round(med[k], 1),
                     "wall_s": [x["wall_s"] for x in v]} for k, v in runs.items()},
        # each process with the same threads (the multi-GPU analogue: one device each)
        "ratio_2proc_vs_1proc": round(med[f"2x{t // 2}"] / med[f"1x{t // 2}"], 2),
        # the same cores shared out as 2 processes or as threads of one
        "ratio_2proc_vs_1proc_same_cores": round(med[f"2x{t // 2}"] / med[f"1x{t}"], 2),
    }, indent=1))


if __name__ == "__main__":
    main()
