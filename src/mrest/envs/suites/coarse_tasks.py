"""Tasks of MT-Coarse: episode sampling, language instructions and success tests.

An episode is a :class:`CoarseEpisode`: a task (``pick_place`` into the bin or onto the plate,
or ``pick_up``), a target object drawn from the split (:func:`mrest.envs.objects.sample_object`),
3-5 distractors that an instruction naming the target cannot mean, and non-overlapping start
poses on the table. Everything is drawn from one ``numpy`` generator, so a seed fixes the episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrest.envs import objects as lib
from mrest.envs.objects import ObjectSpec
from mrest.envs.scene import BIN_INNER_HALF, BIN_WALL_T, PLATE_RADIUS, Placement

TASKS: tuple[str, ...] = ("pick_place", "pick_up", "push")
PUSH_CATEGORIES: tuple[str, ...] = ("block",)
"""Only blocks are pushed: round and tall shapes roll or topple under a pushing gripper."""
PUSH_DISTANCE = 0.08
"""Displacement (m) toward the named receptacle's side that counts as pushed."""
PUSH_MAX_SIDEWAYS = 0.05
"""A pushed block must stay within this (m) of its start across the push direction."""
PUSH_MAX_HEIGHT = 0.02
"""...and its bottom below this height (m): still sliding on the table."""

TEMPLATES: dict[str, tuple[str, ...]] = {
    "pick_place/bin": ("put the {obj} in the bin", "place the {obj} in the bin",
                       "move the {obj} into the bin"),
    "pick_place/plate": ("put the {obj} on the plate", "place the {obj} on the plate",
                         "move the {obj} onto the plate"),
    "pick_up": ("pick up the {obj}", "lift the {obj}", "grab the {obj} and lift it"),
    "push/bin": ("push the {obj} toward the bin", "slide the {obj} toward the bin"),
    "push/plate": ("push the {obj} toward the plate", "slide the {obj} toward the plate"),
}

OBJECT_REGION = ((0.33, 0.66), (-0.30, 0.30))
"""(x range, y range) on the table where objects and receptacles may start (m)."""
RECEPTACLE_X = (0.40, 0.60)
RECEPTACLE_Y = (0.19, 0.26)
"""Bin and plate start at |y| in this range, on opposite sides of the table."""
PICK_UP_HEIGHT = 0.08
"""Lift (m) of an object's bottom above the table that counts as picked up."""

FINGER_DISC = 0.02
"""Radius (m) of the table area each open finger needs beside a target."""
HAND_HALF = (0.035, 0.105)
"""Half extents (m, world x / y) of the Panda hand's footprint around the TCP (it is wide along
the fingers' closing axis, world y)."""
HAND_BOTTOM = 0.045
"""Height (m) of the lowest hand part (finger knuckles) above the TCP."""

_YAW_NOISE = {"block": 0.35, "mug": 0.35, "shoe": 0.3}


@dataclass(frozen=True)
class CoarseEpisode:
    """Everything that defines one MT-Coarse episode."""

    task: str
    """``pick_place`` or ``pick_up``."""
    split: str
    """``train``, ``heldout-visual`` or ``heldout-geometry``."""
    instruction: str
    """The language goal."""
    placements: tuple[Placement, ...]
    """Target first, then distractors."""
    receptacles: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Receptacle name -> (x, y) of its centre."""
    goal: str | None = None
    """Receptacle the target must end in (``pick_place``) or be pushed toward (``push``)."""

    @property
    def target(self) -> ObjectSpec:
        return self.placements[0].obj

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task, "split": self.split, "instruction": self.instruction,
            "goal": self.goal,
            "receptacles": {k: list(v) for k, v in self.receptacles.items()},
            "objects": [{**p.obj.to_dict(), "pose": list(p.pose)} for p in self.placements],
        }


def sample_yaw(rng: np.random.Generator, obj: ObjectSpec) -> float:
    """Start yaw: symmetric shapes anywhere; others near a pose the fixed gripper can grasp."""
    if obj.category in _YAW_NOISE:
        flip = np.pi * float(rng.integers(2))  # handle / toe to either side
        return flip + float(rng.uniform(-1, 1)) * _YAW_NOISE[obj.category]
    return float(rng.uniform(-np.pi, np.pi))


def sample_receptacles(rng: np.random.Generator) -> dict[str, tuple[float, float]]:
    side = 1.0 if rng.integers(2) else -1.0
    out = {}
    for name, s in (("bin", side), ("plate", -side)):
        out[name] = (float(rng.uniform(*RECEPTACLE_X)), s * float(rng.uniform(*RECEPTACLE_Y)))
    return out


def finger_discs(x: float, y: float, obj: ObjectSpec) -> list[tuple[float, float, float]]:
    """Where the open fingers go down beside ``obj`` (they close along world y): 2 discs."""
    off = min(obj.footprint.radius, 0.035) + FINGER_DISC
    return [(x, y - off, FINGER_DISC), (x, y + off, FINGER_DISC)]


def _free(x: float, y: float, r: float, taken: list[tuple[float, float, float]],
          receptacles: dict[str, tuple[float, float]], clearance: float) -> bool:
    if any(np.hypot(x - tx, y - ty) <= r + tr + clearance for tx, ty, tr in taken):
        return False
    # The bin is a square; the plate a disc.
    for name, (rx, ry) in receptacles.items():
        if name == "bin":
            half = BIN_INNER_HALF + BIN_WALL_T + clearance
            if abs(x - rx) < half + r and abs(y - ry) < half + r:
                return False
        elif np.hypot(x - rx, y - ry) <= PLATE_RADIUS + r + clearance:
            return False
    return True


def push_path_discs(x: float, y: float, obj: ObjectSpec, direction: float
                    ) -> list[tuple[float, float, float]]:
    """Table area a push along world y (``direction`` = +-1) sweeps: pusher start to goal."""
    r = obj.footprint.radius
    ts = np.arange(-(r + 0.045), PUSH_DISTANCE + 0.03 + 1e-9, 0.02)
    return [(x, y + direction * float(t), r) for t in ts]


def place_objects(rng: np.random.Generator, objs: list[ObjectSpec],
                  receptacles: dict[str, tuple[float, float]], clearance: float = 0.015,
                  tries: int = 200, push_toward: str | None = None) -> list[Placement] | None:
    """Non-overlapping start poses for ``objs`` (None if the table is too crowded).

    The first object is the target: the places its open fingers will go down into (or, with
    ``push_toward``, the whole push path) are kept free of other objects and of the receptacles,
    and no object tall enough to meet the (wide) hand stands under it while it works there, so
    the task is never blocked from the start.
    """
    (x0, x1), (y0, y1) = OBJECT_REGION
    taken: list[tuple[float, float, float]] = []
    hand_zone = (0.0, 0.0, 0.0, 0.0, np.inf)
    out = []
    for i, obj in enumerate(objs):
        r = obj.footprint.radius
        for _ in range(tries):
            x, y = float(rng.uniform(x0 + r, x1 - r)), float(rng.uniform(y0 + r, y1 - r))
            if not _free(x, y, r, taken, receptacles, clearance):
                continue
            if i == 0:
                keep_free = _target_zone(x, y, obj, receptacles, push_toward)
                if not all(_free(fx, fy, fr, taken, receptacles, 0.005)
                           for fx, fy, fr in keep_free):
                    continue
            elif _under_hand(x, y, obj, hand_zone):
                continue
            break
        else:
            return None
        taken.append((x, y, r))
        if i == 0:
            taken.extend(keep_free)
            hand_zone = _hand_zone(x, y, obj, receptacles, push_toward)
        out.append(Placement(obj, (x, y, sample_yaw(rng, obj))))
    return out


def _hand_zone(x: float, y: float, obj: ObjectSpec, receptacles: dict[str, tuple[float, float]],
               push_toward: str | None) -> tuple[float, float, float, float, float]:
    """(x_lo, x_hi, y_lo, y_hi, z): the box the hand sweeps over the target, above height z."""
    fp = obj.footprint
    hx, hy = HAND_HALF[0] + abs(fp.grasp_x), HAND_HALF[1]
    if push_toward is None:
        return (x - hx, x + hx, y - hy, y + hy, fp.grasp_z + HAND_BOTTOM)
    direction = float(np.sign(receptacles[push_toward][1] - y)) or 1.0
    ends = (y - direction * (fp.radius + 0.03), y + direction * (PUSH_DISTANCE + 0.02))
    tcp_z = max(0.018, 0.5 * fp.height)
    return (x - hx, x + hx, min(ends) - hy, max(ends) + hy, tcp_z + HAND_BOTTOM)


def _under_hand(x: float, y: float, obj: ObjectSpec,
                zone: tuple[float, float, float, float, float]) -> bool:
    """Whether ``obj`` at (x, y) is tall enough, and near enough, to meet the working hand."""
    x_lo, x_hi, y_lo, y_hi, z = zone
    r = obj.footprint.radius
    return (obj.footprint.height > z - 0.005 and x_lo - r < x < x_hi + r
            and y_lo - r < y < y_hi + r)


def _target_zone(x: float, y: float, obj: ObjectSpec, receptacles: dict[str, tuple[float, float]],
                 push_toward: str | None) -> list[tuple[float, float, float]]:
    if push_toward is None:
        return finger_discs(x, y, obj)
    direction = float(np.sign(receptacles[push_toward][1] - y)) or 1.0
    return push_path_discs(x, y, obj, direction)


def sample_episode(rng: np.random.Generator, split: str, tasks: tuple[str, ...] = TASKS,
                   n_distractors: tuple[int, int] = (3, 5)) -> CoarseEpisode:
    """Draw a task, a target of ``split``, distractors, poses and an instruction."""
    if split not in lib.SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {lib.SPLITS}")
    unknown = set(tasks) - set(TASKS)
    if unknown or not tasks:
        raise ValueError(f"unknown tasks {sorted(unknown)}; choose from {TASKS}")
    task = str(rng.choice(list(tasks)))
    while True:
        target = lib.sample_object(rng, split)
        if task == "push" and target.category not in PUSH_CATEGORIES:
            continue
        n = int(rng.integers(n_distractors[0], n_distractors[1] + 1))
        objs = [target, *lib.sample_distractors(rng, split, target, n)]
        receptacles = sample_receptacles(rng)
        goal = str(rng.choice(list(receptacles))) if task != "pick_up" else None
        placements = place_objects(rng, objs, receptacles,
                                   push_toward=goal if task == "push" else None)
        if placements is not None:
            break
    key = f"{task}/{goal}" if goal else task
    instruction = str(rng.choice(TEMPLATES[key])).format(obj=target.description)
    return CoarseEpisode(task, split, instruction, tuple(placements), receptacles, goal)


def push_direction(episode: CoarseEpisode) -> float:
    """+1 or -1: the world-y direction from the target's start toward the goal receptacle."""
    assert episode.goal is not None
    y0 = episode.placements[0].pose[1]
    return float(np.sign(episode.receptacles[episode.goal][1] - y0)) or 1.0


def pushed_enough(episode: CoarseEpisode, obj_pos: np.ndarray) -> bool:
    """Whether the target slid ``PUSH_DISTANCE`` toward the goal's side, staying on the table."""
    x0, y0, _ = episode.placements[0].pose
    along = (obj_pos[1] - y0) * push_direction(episode)
    return bool(along >= PUSH_DISTANCE and abs(obj_pos[0] - x0) < PUSH_MAX_SIDEWAYS
                and obj_pos[2] < PUSH_MAX_HEIGHT)


def in_receptacle(goal: str, centre: tuple[float, float], obj_pos: np.ndarray) -> bool:
    """Whether an object's bottom centre ``obj_pos`` rests in/on receptacle ``goal``."""
    dx, dy = obj_pos[0] - centre[0], obj_pos[1] - centre[1]
    if goal == "bin":
        inside = max(abs(dx), abs(dy)) < BIN_INNER_HALF
        return bool(inside and obj_pos[2] < 0.05)
    if goal == "plate":
        return bool(np.hypot(dx, dy) < PLATE_RADIUS * 0.9 and -0.01 < obj_pos[2] < 0.03)
    raise ValueError(f"unknown receptacle {goal!r}")
