"""Where a trained policy fails on MT-Coarse: rollouts with the simulator's privileged state.

    python benchmarks/coarse_failure_modes.py --checkpoint RUN [--episodes-per-task 10]
        [--tasks pick_place,pick_up,push] [--split train] [--seed-set validation]

Rolls out the policy exactly as ``mrest eval`` does (every stage at its own rate on the virtual
clock, the scene drawn as the training data was, the same episode seeds), and reads the
simulator's state beside it -- the policy never sees it. Per episode: whether it succeeded,
the keypoint token's error on the named object over the first 30 control ticks (when the
policy has keypoint tokens), and what the hand did: the first time the gripper command
switched to close, how far the hand was then from the grasp point (horizontal, and height
above it), how close it ever came, and how much it still moved over the last 50 ticks.
Each episode gets one label:

* ``success``;
* ``closed_from_start``: the first command was already "close" and it never opened;
* ``never_closed``: the gripper command never switched to close;
* ``closed_off_target``: it closed more than 1 cm beside or 1.5 cm above the grasp point;
* ``closed_on_target_but_failed``: it closed near the grasp point and still failed;
* a failed push (its expert closes the gripper first, so the gripper says nothing there),
  by what the block did: ``push_untouched`` (it moved less than 1 cm), ``push_wrong_way``
  (it ended behind its start), ``push_drifted`` (it slid 5 cm or more sideways, or left the
  table: the success rule's limits), ``push_short`` (toward the goal, but less than the 8 cm
  that count), ``push_failed_other`` (none of these at the end).

Prints JSON: the per-label counts per task, then every episode.
"""

from __future__ import annotations

import argparse
import collections
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mrest.envs  # noqa: F401  (MUJOCO_GL before mujoco)
from mrest.checkpoints.identity import document_task_config, read_checkpoint
from mrest.checkpoints.store import load_policy
from mrest.envs.suites.coarse_tasks import (
    PUSH_DISTANCE,
    PUSH_MAX_HEIGHT,
    PUSH_MAX_SIDEWAYS,
    push_direction,
)
from mrest.eval.rollout import run_episode as rollout_episode
from mrest.eval.seeds import episode_seed
from mrest.eval.suite_io import make_env, recorded_env

XY_TOLERANCE_M = 0.01
Z_TOLERANCE_M = 0.015
EARLY_TICKS = 30
LAST_TICKS = 50
UNTOUCHED_M = 0.01


class KeypointTap:
    """Keeps the world (x, y) the policy's keypoint head reads off the newest mid output."""

    def __init__(self, policy: Any):
        self.latest: np.ndarray | None = None
        self.n = int(getattr(policy, "n_keypoints", 0))
        if not self.n:
            return
        inner = policy.fast_raw

        def fast_raw(inputs: Any, mid_out: Any, mid_missing: Any) -> torch.Tensor:
            if mid_out is not None:
                with torch.no_grad():
                    kp = policy.keypoint_head(mid_out[:, 2:2 + self.n].to(policy.device))
                self.latest = kp[0].cpu().numpy()  # (K, 2)
            return inner(inputs, mid_out, mid_missing)

        policy.fast_raw = fast_raw


def run_episode(env: Any, policy: Any, tap: KeypointTap, task: str, index: int, seed: int
                ) -> dict[str, Any]:
    """One ``mrest eval`` rollout, with the simulator's state read before every action."""
    hand, grips, kp_err, obj = [], [], [], []
    close: dict[str, Any] | None = None
    tap.latest = None

    def on_action(env: Any, action: Any) -> None:
        nonlocal close
        a = np.asarray(action, np.float32).reshape(-1)
        ps = env.unwrapped.privileged_state()
        off = ps["tcp"] - ps["grasp_point"]                     # (3,) hand - grasp point
        g = float(a[3])
        if close is None and grips and g > 0 >= grips[-1]:
            close = {"tick": len(grips), "xy_m": float(np.linalg.norm(off[:2])),
                     "above_m": float(off[2])}
        if tap.latest is not None and len(kp_err) < EARLY_TICKS:
            kp_err.append(float(np.linalg.norm(tap.latest[0] - ps["object_pos"][:2])))
        hand.append((float(np.linalg.norm(off[:2])), float(np.linalg.norm(a[:3]))))
        obj.append(np.asarray(ps["object_pos"], np.float64).copy())
        grips.append(g)

    result, _ = rollout_episode(env, policy, task, index, seed, on_action=on_action)
    h = np.asarray(hand)
    row = {"task": task, "seed": int(seed), "instruction": result.instruction,
           "success": result.success, "ticks": len(grips),
           "keypoint_object_error_m": float(np.median(kp_err)) if kp_err else None,
           "first_close": close, "closest_xy_m": float(h[:, 0].min()),
           "final_xy_m": float(h[-1, 0]),
           "last_motion_m_per_tick": float(h[-LAST_TICKS:, 1].mean()),
           "closed_share": float(np.mean(np.asarray(grips) > 0))}
    if task == "push":
        row["push"] = push_outcome(env, obj)
    row["label"] = label(row, grips)
    return row


def push_outcome(env: Any, obj: list[np.ndarray]) -> dict[str, float]:
    """What the named block did: displacement toward the goal's side, sideways, its height."""
    start, end = obj[0], obj[-1]
    d = push_direction(env.unwrapped.episode)
    return {"along_m": float((end[1] - start[1]) * d), "sideways_m": float(abs(end[0] - start[0])),
            "moved_m": float(np.linalg.norm(end[:2] - start[:2])), "final_z_m": float(end[2])}


def label(row: dict[str, Any], grips: list[float]) -> str:
    if row["success"]:
        return "success"
    if row["task"] == "push":  # its expert closes the gripper first and pushes with it
        o = row["push"]
        if o["moved_m"] < UNTOUCHED_M:
            return "push_untouched"
        if o["along_m"] < 0:
            return "push_wrong_way"
        if o["sideways_m"] >= PUSH_MAX_SIDEWAYS or o["final_z_m"] >= PUSH_MAX_HEIGHT:
            return "push_drifted"
        return "push_short" if o["along_m"] < PUSH_DISTANCE else "push_failed_other"
    return close_label(bool(grips) and all(g > 0 for g in grips), row["first_close"]) \
        or "closed_on_target_but_failed"


def close_label(closed_from_start: bool, first_close: dict[str, Any] | None) -> str | None:
    """``closed_from_start``, ``never_closed`` or ``closed_off_target`` (the pick readers'
    first gripper labels), or None when the first close came near the grasp point."""
    if closed_from_start:
        return "closed_from_start"
    if first_close is None:
        return "never_closed"
    if first_close["xy_m"] > XY_TOLERANCE_M or first_close["above_m"] > Z_TOLERANCE_M:
        return "closed_off_target"
    return None


def rollout_args(description: str, tasks: str) -> argparse.Namespace:
    """The command line the MT-Coarse and MT-Precise readers share."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--checkpoint", required=True, help="run or checkpoint directory")
    p.add_argument("--episodes-per-task", type=int, default=10)
    p.add_argument("--tasks", default=tasks)
    p.add_argument("--split", default="train")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (as mrest eval --seed)")
    p.add_argument("--seed-set", default="validation", choices=("validation", "test"))
    return p.parse_args()


def rollout_report(suite: str, args: argparse.Namespace,
                   run_one: Callable[[Any, Any, KeypointTap, str, int, int], dict[str, Any]]
                   ) -> dict[str, Any]:
    """``run_one(env, policy, tap, task, index, seed)`` over ``args.episodes_per_task`` seeded
    episodes of each task -> the JSON report: label counts per task and overall, every row."""
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    task_config = document_task_config(read_checkpoint(Path(args.checkpoint))[1])
    env_kwargs = recorded_env(suite, task_config)
    tap = KeypointTap(policy)
    rows = []
    for task in args.tasks.split(","):
        env = make_env(suite, task, args.split, env_kwargs)
        for i in range(args.episodes_per_task):
            seed = episode_seed(args.seed, task, i, args.seed_set)
            rows.append(run_one(env, policy, tap, task, i, seed))
        env.close()
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in rows:
        counts[r["task"]][r["label"]] += 1
        counts["all"][r["label"]] += 1
    return {"checkpoint": args.checkpoint, "split": args.split, "seed_set": args.seed_set,
            "labels": {k: dict(v) for k, v in counts.items()}, "episodes": rows}


def main() -> None:
    args = rollout_args(__doc__.split("\n\n")[0], "pick_place,pick_up,push")
    print(json.dumps(rollout_report("coarse", args, run_episode), indent=1))


if __name__ == "__main__":
    main()
