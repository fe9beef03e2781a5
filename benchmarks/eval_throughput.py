"""Evaluation throughput: one worker against K spawned workers, same episodes, same run.

Evaluates a checkpoint on a suite split twice, side by side: ``workers=1`` (in-process) and
``workers=K`` (spawned processes, each loading the checkpoint itself), and checks that both give
the same per-episode results. Reports end-to-end wall time (policy loading and worker start-up
included), episodes per minute, simulated seconds per wall second (real-time factor of
evaluation, policy stages included) and the speed-up.

    python benchmarks/eval_throughput.py --checkpoint RUN/checkpoint [--suite coarse]
        [--episodes-per-task 2] [--workers 2] [--max-steps 300] [--seed 0]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from mrest.eval.evaluate import evaluate


def _measure(checkpoint: str, suite: str, episodes: int, workers: int, max_steps: int | None,
             seed: int) -> dict:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = evaluate(checkpoint, suite, "train", episodes, workers=workers, seed=seed,
                       out_dir=tmp, progress=False, max_steps=max_steps)
    wall = time.perf_counter() - t0  # end to end: loading the policy / starting workers too
    sim_s = sum(e.duration for e in res.episodes)
    return {"workers": workers, "wall_s": wall, "rollout_wall_s": res.wall_s,
            "episodes": len(res.episodes), "episodes_per_min": 60 * len(res.episodes) / wall,
            "sim_s": sim_s, "real_time_factor": sim_s / wall,
            "success_mean": res.success_mean,
            "_outcomes": [(e.task, e.seed, e.success, e.steps) for e in res.episodes]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--suite", default="coarse")
    ap.add_argument("--episodes-per-task", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    serial = _measure(a.checkpoint, a.suite, a.episodes_per_task, 1, a.max_steps, a.seed)
    parallel = _measure(a.checkpoint, a.suite, a.episodes_per_task, a.workers, a.max_steps,
                        a.seed)
    same = serial.pop("_outcomes") == parallel.pop("_outcomes")
    print(json.dumps({"benchmark": "eval_throughput", "suite": a.suite,
                      "checkpoint": a.checkpoint, "max_steps": a.max_steps,
                      "cpu_count": os.cpu_count(), "serial": serial, "parallel": parallel,
                      "speedup": serial["wall_s"] / parallel["wall_s"],
                      "parallel_matches_serial": same}, indent=1))


if __name__ == "__main__":
    main()
