"""Where a trained policy fails on MT-Precise: rollouts with the simulator's privileged state.

    python benchmarks/precise_failure_modes.py --checkpoint RUN [--episodes-per-task 10]
        [--tasks insert_peg,shape_sort] [--split train] [--seed-set validation]

Rolls out the policy exactly as ``mrest eval`` does (every stage at its own rate on the virtual
clock, the scene drawn as the training data was, the same episode seeds) and reads the
simulator beside it -- the policy never sees that. Per episode: the keypoint token's error on
the held object over the first 30 control ticks (when the policy has keypoint tokens; the
label is the object's position, its centre, not the grasp point), the first "close" command
(past halfway from the expert's pre-grasp opening, itself a positive command, to fully closed)
and where the hand was then against the grasp point, when both finger pads first touched the
held object, how far the object ever rose, and, for the two placing tasks (``insert_peg``: the
ring onto the named peg; ``shape_sort``: the piece into its hole), how close the carried
object's centre came to the goal axis (per-axis error, the success rule's measure), where it
ended, and whether the gripper opened after the grasp. Each episode gets one label, the first that
applies:

* ``success``;
* ``closed_from_start``: the command was "close" from the first tick on and never opened;
* ``never_closed``: the gripper command never switched to close;
* ``closed_off_target``: it closed more than 1 cm beside or 1.5 cm above the grasp point (the
  MT-Coarse reader's tolerances);
* ``not_grasped``: closed near the grasp point, but the two pads never touched the object
  together;
* ``not_lifted``: grasped, and the object never rose 1 cm (``usb_out``: the stick was
  grasped and not pulled out far enough; ``pick_lift``: never the 10 cm the rule asks);
* ``dropped``: ``pick_lift`` only: lifted high enough, not held at the end;
* ``never_over_goal``: carried, and its centre never came within 1 cm of the goal axis;
* ``misaligned``: within 1 cm, never within the fit's clearance + 2 mm (the success rule's
  tolerance);
* ``aligned_not_seated``: aligned within that tolerance while carried and still not seated
  at the end (jammed on the fit's top, or let go of too early).

Prints JSON: the per-label counts per task, then every episode.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

import mrest.envs  # noqa: F401  (MUJOCO_GL before mujoco)

# run as a script, this directory is on sys.path: the keypoint tap, the close labels and the
# rollout loop are MT-Coarse's
from coarse_failure_modes import (  # noqa: E402  (after mrest.envs)
    EARLY_TICKS,
    KeypointTap,
    close_label,
    rollout_args,
    rollout_report,
)
from mrest.envs.experts.precise import CLOSE, PreciseExpertConfig, grip_for_width
from mrest.envs.suites.precise_fixtures import LIFT_HEIGHT, SUCCESS_XY_TOL
from mrest.eval.rollout import run_episode as rollout_episode

LIFTED_M = 0.01
NEAR_GOAL_M = 0.01
OBJECT_KEY = {"insert_peg": "ring_pos", "pick_lift": "object_pos", "shape_sort": "piece_pos",
              "usb_out": "usb_pos"}
"""The privileged-state entry holding the held object's position, per task."""
GOAL_KEY = {"insert_peg": "peg_xy", "shape_sort": "hole_xy"}
"""The goal axis (x, y) of the placing tasks."""
GRIP = 3
"""Index of the gripper command in the action (-1 open ... 1 closed), as MT-Coarse."""
FINGER_ROOM = PreciseExpertConfig().finger_room


def close_threshold(grasp_width: float) -> float:
    """Gripper command halfway between the expert's pre-grasp opening and closed."""
    return 0.5 * (grip_for_width(grasp_width + 2 * FINGER_ROOM) + CLOSE)


def run_episode(env: Any, policy: Any, tap: KeypointTap, task: str, index: int, seed: int
                ) -> dict[str, Any]:
    """One ``mrest eval`` rollout, with the simulator's state read before every action."""
    tap.latest = None
    kp_err: list[float] = []
    grips: list[float] = []
    obj: list[np.ndarray] = []
    both_touch: list[bool] = []
    goal_err: list[float] = []
    close: dict[str, Any] | None = None
    state: dict[str, Any] = {}

    def on_action(env: Any, action: Any) -> None:
        nonlocal close, state
        a = np.asarray(action, np.float32).reshape(-1)
        state = env.unwrapped.privileged_state()
        off = state["tcp"] - state["grasp_point"]                # (3,) hand - grasp point
        g = float(a[GRIP]) - close_threshold(float(state["grasp_width"]))  # > 0: closing
        if close is None and g > 0 and (not grips or grips[-1] <= 0):
            close = {"tick": len(grips), "xy_m": float(np.linalg.norm(off[:2])),
                     "above_m": float(off[2])}
        pos = np.asarray(state[OBJECT_KEY[task]], np.float64).copy()
        if tap.latest is not None and len(kp_err) < EARLY_TICKS:
            kp_err.append(float(np.linalg.norm(tap.latest[0] - pos[:2])))
        if task in GOAL_KEY:
            goal_err.append(float(np.abs(pos[:2] - state[GOAL_KEY[task]]).max()))
        obj.append(pos)
        both_touch.append(bool(state["touching"][0] and state["touching"][1]))
        grips.append(g)

    result, _ = rollout_episode(env, policy, task, index, seed, on_action=on_action)
    rise = np.asarray([p[2] - obj[0][2] for p in obj])
    grasped = [i for i, t in enumerate(both_touch) if t]
    row: dict[str, Any] = {
        "task": task, "seed": int(seed), "instruction": result.instruction,
        "success": result.success, "ticks": len(grips),
        "keypoint_object_error_m": float(np.median(kp_err)) if kp_err else None,
        "first_close": close,
        "grasp_tick": grasped[0] if grasped else None,
        "max_rise_m": float(rise.max()), "final_rise_m": float(rise[-1]),
        "held_at_end": both_touch[-1], "closed_from_start": all(g > 0 for g in grips),
        "opened_after_grasp": bool(grasped and any(g <= 0 for g in grips[grasped[0]:]))}
    if task in GOAL_KEY:
        carried = [e for e, r in zip(goal_err, rise, strict=True) if r > LIFTED_M]
        row["closest_carried_goal_m"] = min(carried) if carried else None
        row["final_goal_m"] = goal_err[-1]
        row["fit_tolerance_m"] = float(state["clearance"]) + SUCCESS_XY_TOL
    if task == "usb_out":
        row["final_slide_m"] = float(state["slide"])
    row["label"] = label(row)
    return row


def label(row: dict[str, Any]) -> str:
    """The first label of the module docstring that applies."""
    if row["success"]:
        return "success"
    closing = close_label(row["closed_from_start"], row["first_close"])
    if closing is not None:
        return closing
    if row["grasp_tick"] is None:
        return "not_grasped"
    task = row["task"]
    if task == "usb_out" or row["max_rise_m"] < (LIFT_HEIGHT if task == "pick_lift"
                                                 else LIFTED_M):
        return "not_lifted"
    if task == "pick_lift":
        return "dropped"
    near = row["closest_carried_goal_m"]
    if near is None or near > NEAR_GOAL_M:
        return "never_over_goal"
    if near > row["fit_tolerance_m"]:
        return "misaligned"
    return "aligned_not_seated"


def main() -> None:
    args = rollout_args(__doc__.split("\n\n")[0], "insert_peg,shape_sort")
    print(json.dumps(rollout_report("precise", args, run_episode), indent=1, default=float))


if __name__ == "__main__":
    main()
