"""MT-Coarse: Franka table-top pick-and-place / pick-up with language goals (MuJoCo).

Streams (names are a fixed contract; see :mod:`mrest.envs.base` for the observation layout):

=====================  ==========  ======================================================
``third_person_rgb``   (H, W, 3)   uint8 static camera, 30 Hz (small preset 96x96)
``wrist_rgb``          (h, w, 3)   uint8 camera on the hand, 30 Hz (small preset 64x64)
``force_torque``       (6,)        float32 wrist wrench [Fx Fy Fz N, Tx Ty Tz Nm] in the sensor
                                   frame, hand weight compensated (about 0 in free space), 250 Hz
``proprio``            (7,)        float32 [TCP x, y, z (m, robot base frame), gripper width
                                   (m, 0..0.08), lead dx, dy, dz (m): the commanded TCP target
                                   minus the measured TCP], 250 Hz
``action``             (4,)        float32 [dx, dy, dz, grip], 75 Hz (recorded at tick times)
=====================  ==========  ======================================================

Action: ``dx, dy, dz`` move the commanded TCP target by that many metres this control tick
(each clipped to ``max_delta``); the target is kept inside the workspace box and at most
``max_lead`` ahead of the measured TCP (all limits live in :meth:`CoarseEnv._set_action`).
``grip`` in [-1, 1]: -1 fully open, +1 closed (squeezing with the servo's force limit); values in
between command a proportional finger opening. The hand always points down.

Tasks: ``pick_place`` (into the bin / onto the plate), ``pick_up``, ``push`` (a block toward the
bin's or the plate's side of the table, >= 8 cm); instructions from templates in
:mod:`mrest.envs.suites.coarse_tasks`.

Ids: ``mrest/Coarse-v0`` (all tasks), ``mrest/CoarsePickPlace-v0``, ``mrest/CoarsePickUp-v0``,
``mrest/CoarsePush-v0``;
kwargs: ``preset`` (suite preset ``"small"`` / ``"full"``), ``split``, ``task`` (one task) or
``tasks``, ``render_mode``, a full ``config``, or any :class:`CoarseConfig` field as an
override.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from mrest.envs.objects import SPLITS
from mrest.envs.suites.coarse_config import CoarseConfig, make_config
from mrest.envs.suites.coarse_tasks import (
    PICK_UP_HEIGHT,
    TASKS,
    CoarseEpisode,
    in_receptacle,
    pushed_enough,
    sample_episode,
)
from mrest.envs.suites.franka_table import FrankaTableEnv, franka_sensor_specs
from mrest.streams import StageSpec, StreamSpec


def default_stages() -> tuple[StageSpec, ...]:
    """MResT's three stages over MT-Coarse's streams (slow 5 Hz, mid 20 Hz, fast 75 Hz)."""
    return (
        StageSpec("slow", 5.0, streams=("third_person_rgb",)),
        StageSpec("mid", 20.0, streams=("wrist_rgb",), upstream=("slow",)),
        StageSpec("fast", 75.0, streams=("force_torque", "proprio"), upstream=("mid",)),
    )


def sensor_specs(cfg: CoarseConfig) -> dict[str, StreamSpec]:
    return franka_sensor_specs(cfg)


class CoarseEnv(FrankaTableEnv):
    """The MT-Coarse Gymnasium environment (see the module docstring)."""

    suite_name = "coarse"
    suite_version = "0.2"  # 0.2: proprio carries the commanded-target lead
    default_env_id = "mrest/Coarse-v0"
    config_type = CoarseConfig

    def __init__(self, preset: str = "small", split: str | None = None,
                 tasks: tuple[str, ...] | None = None, task: str | None = None,
                 render_mode: str | None = None, config: CoarseConfig | None = None,
                 **overrides: Any):
        cfg = config or make_config(preset, **overrides)
        if split is not None:
            cfg = replace(cfg, split=split)
        if task is not None:
            tasks = (task,)
        if tasks is not None:
            unknown = set(tasks) - set(TASKS)
            if unknown or not tasks:
                raise ValueError(f"unknown tasks {sorted(unknown)}; choose from {TASKS}")
            cfg = replace(cfg, tasks=tuple(tasks))
        super().__init__(cfg, render_mode)
        self.episode: CoarseEpisode | None = None

    # ------------------------------------------------------------------ simulation

    def _build_sim(self):
        from mrest.envs.suites.coarse_sim import CoarseSim

        return CoarseSim(self.cfg)

    def _sample_episode(self, rng: np.random.Generator, split: str,
                        tasks: tuple[str, ...]) -> CoarseEpisode:
        return sample_episode(rng, split, tasks, self.cfg.n_distractors)

    def _object_pos(self) -> np.ndarray:
        return self.sim.scene.slot_pose(0)[0]  # the named object is slot 0

    # ------------------------------------------------------------------ task

    def is_success(self) -> bool:
        ep = self.episode
        if ep is None:
            return False
        pos, _ = self.sim.scene.slot_pose(0)
        if ep.task == "pick_up":
            left, right = self.sim.target_touching_pads()
            return bool(pos[2] > PICK_UP_HEIGHT and left and right)
        if ep.task == "push":
            return pushed_enough(ep, pos)
        assert ep.goal is not None
        if not in_receptacle(ep.goal, ep.receptacles[ep.goal], pos):
            return False
        return not any(self.sim.target_touching_pads())

    def privileged_state(self) -> dict[str, Any]:
        """Target object pose, its geometry, goal location, TCP, commanded target, gripper."""
        return self.sim.privileged_state(self.episode)

    def default_stages(self) -> tuple[StageSpec, ...]:
        return default_stages()


def make_expert(env: CoarseEnv):
    from mrest.envs.experts.pick_place import PickPlaceExpert

    return PickPlaceExpert()


def _suite_info():
    from mrest.envs.suites import SuiteInfo

    return SuiteInfo(
        name="coarse",
        env_entry="mrest.envs.suites.coarse:CoarseEnv",
        expert_entry="mrest.envs.suites.coarse:make_expert",
        stages_entry="mrest.envs.suites.coarse:default_stages",
        env_ids={"mrest/Coarse-v0": {},
                 "mrest/CoarsePickPlace-v0": {"tasks": ("pick_place",)},
                 "mrest/CoarsePickUp-v0": {"tasks": ("pick_up",)},
                 "mrest/CoarsePush-v0": {"tasks": ("push",)}},
        tasks=TASKS,
        splits=SPLITS,
        max_episode_steps=None,
        description="Franka table-top pick-and-place / pick-up with language goals",
    )


SUITE = _suite_info()
