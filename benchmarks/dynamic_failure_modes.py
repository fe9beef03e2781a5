"""Where a trained policy fails on MT-Dynamic: rollouts with the simulator's privileged state.

    python benchmarks/dynamic_failure_modes.py --checkpoint RUN [--episodes 20]
        [--split train] [--seed-set validation]

Rolls out the policy exactly as ``mrest eval`` does (every stage at its own rate on the virtual
clock, the scene drawn as the training data was, the same episode seeds) and reads the
simulator beside it -- the policy never sees that. Per episode: the keypoint token's error on
the named block over the first 30 control ticks (when the policy has keypoint tokens), how
close the grasp point came to the named block and to the other one, when the hand first
touched each, the first "close" command and how long after the touch it came and after the
newest mid-stage (wrist camera) output it came (does the close follow the camera or the
force-torque jump?), the named block's peak tilt, and whether the robot fell. Each episode
gets one label, the first that applies:

* ``success``;
* ``robot_fell``: the ballbot lost its balance;
* ``went_to_other_block``: the hand touched the other block first, or never touched the named
  one and came closer to the other (a grounding error);
* ``never_reached``: the hand never touched the named block;
* ``toppled``: it touched the named block and the block tipped past 45 degrees (the reaction
  came too late, or never);
* ``never_closed``: touched, still upright, and the gripper was never commanded closed after
  the touch;
* ``grasped_not_held``: touched, upright, closed, and the success rule (lifted upright in the
  gripper for its hold time) was still not met.

Prints JSON: the label counts, then every episode.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mrest.envs  # noqa: F401  (MUJOCO_GL before mujoco)

# run as a script, this directory is on sys.path: the keypoint tap is MT-Coarse's
from coarse_failure_modes import KeypointTap  # noqa: E402  (after mrest.envs: MUJOCO_GL)
from mrest.checkpoints.identity import document_task_config, read_checkpoint
from mrest.checkpoints.store import load_policy
from mrest.envs.suites.dynamic import ACTION_LAYOUT, SUITE_NAME, TASKS
from mrest.eval.rollout import run_episode as rollout_episode
from mrest.eval.seeds import episode_seed


class MidTap:
    """Marks the control ticks at which the fast stage got a new mid-stage output."""

    def __init__(self, policy: Any):
        self.new = False
        self._last: Any = None
        inner = policy.fast_raw

        def fast_raw(inputs: Any, mid_out: Any, mid_missing: Any) -> torch.Tensor:
            self.new = mid_out is not None and mid_out is not self._last
            self._last = mid_out
            return inner(inputs, mid_out, mid_missing)

        policy.fast_raw = fast_raw


EARLY_TICKS = 30
TOPPLED_DEG = 45.0
GRIP = sum(w for _, w in ACTION_LAYOUT[:-1])
"""Index of the gripper command in the action (-1 open ... 1 closed)."""


def run_episode(env: Any, policy: Any, tap: KeypointTap, mid: MidTap, index: int, seed: int
                ) -> dict[str, Any]:
    """One ``mrest eval`` rollout, with the simulator's state read before every action."""
    u = env.unwrapped
    tap.latest = None
    mid_ticks: list[int] = []
    ticks = 0
    near = [np.inf, np.inf]
    touch: list[int | None] = [None, None]
    close_tick: int | None = None
    kp_err: list[float] = []
    peak_tilt = 0.0
    fell = False

    def on_action(env: Any, action: Any) -> None:
        nonlocal ticks, close_tick, peak_tilt, fell
        a = np.asarray(action, np.float32).reshape(-1)
        if mid.new:  # this tick's action is the first made from a new mid-stage output
            mid_ticks.append(ticks)
            mid.new = False  # a fast stage slower than the control rate skips ticks
        ps = u.privileged_state()
        target = int(ps["target"])
        for k, i in enumerate((target, 1 - target)):
            near[k] = min(near[k], float(np.linalg.norm(ps["ee_pos"] - ps["block_pos"][i])))
            if touch[k] is None and u.sim.hand_touches(i):
                touch[k] = ticks
        if close_tick is None and touch[0] is not None and a[GRIP] > 0:
            close_tick = ticks
        if tap.latest is not None and len(kp_err) < EARLY_TICKS:
            kp_err.append(float(np.linalg.norm(tap.latest[0] - ps["block_pos"][target][:2])))
        peak_tilt = max(peak_tilt, float(ps["block_tilt_deg"][target]))
        fell = fell or bool(ps["robot_fell"])
        ticks += 1

    result, _ = rollout_episode(env, policy, TASKS[0], index, seed, on_action=on_action)
    row = {"seed": int(seed), "instruction": result.instruction, "success": result.success,
           "ticks": ticks,
           "keypoint_block_error_m": float(np.median(kp_err)) if kp_err else None,
           "closest_to_named_m": near[0], "closest_to_other_m": near[1],
           "touch_tick": {"named": touch[0], "other": touch[1]},
           "close_after_touch_ticks": (None if close_tick is None or touch[0] is None
                                       else close_tick - touch[0]),
           "close_after_mid_output_ticks": (None if close_tick is None else close_tick - max(
               (t for t in mid_ticks if t <= close_tick), default=0)),
           "peak_named_tilt_deg": peak_tilt, "robot_fell": fell}
    row["label"] = label(row)
    return row


def label(row: dict[str, Any]) -> str:
    """The first label of the module docstring that applies."""
    named, other = row["touch_tick"]["named"], row["touch_tick"]["other"]
    if row["success"]:
        return "success"
    if row["robot_fell"]:
        return "robot_fell"
    if (other is not None and (named is None or other < named)) or \
            (named is None and row["closest_to_other_m"] < row["closest_to_named_m"]):
        return "went_to_other_block"
    if named is None:
        return "never_reached"
    if row["peak_named_tilt_deg"] > TOPPLED_DEG:
        return "toppled"
    if row["close_after_touch_ticks"] is None:
        return "never_closed"
    return "grasped_not_held"


def main() -> None:
    from mrest.eval.suite_io import make_env, recorded_env

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="run or checkpoint directory")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--split", default="train")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (as mrest eval --seed)")
    p.add_argument("--seed-set", default="validation", choices=("validation", "test"))
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    task_config = document_task_config(read_checkpoint(Path(args.checkpoint))[1])
    env = make_env(SUITE_NAME, TASKS[0], args.split, recorded_env(SUITE_NAME, task_config))
    tap, mid = KeypointTap(policy), MidTap(policy)
    rows = [run_episode(env, policy, tap, mid, i,
                        episode_seed(args.seed, TASKS[0], i, args.seed_set))
            for i in range(args.episodes)]
    env.close()
    counts = collections.Counter(r["label"] for r in rows)
    print(json.dumps({"checkpoint": args.checkpoint, "split": args.split,
                      "seed_set": args.seed_set, "labels": dict(counts), "episodes": rows},
                     indent=1, default=float))


if __name__ == "__main__":
    main()
