"""MT-Precise: Franka precision tasks where the wrist camera and force-torque decide success.

Four tasks after the paper's RLBench set, re-created in MuJoCo on MT-Coarse's Franka with
orientations restricted so that the hand never rotates (see
:mod:`mrest.envs.suites.precise_tasks`): ``insert_peg`` (a square ring onto the named one of
three coloured pegs, 1.5 mm clearance), ``pick_lift`` (a 2-3.4 cm object among distractors),
``shape_sort`` (a square prism or a cylinder through its hole in a sorter box, 1 mm clearance),
``usb_out`` (a USB stick pulled out of a computer's port against 8 N of friction).

Streams, rates and the action are MT-Coarse's exactly (:mod:`mrest.envs.suites.coarse`):

=====================  ==========  ======================================================
``third_person_rgb``   (H, W, 3)   uint8 static camera, 30 Hz (small preset 96x96)
``wrist_rgb``          (h, w, 3)   uint8 camera on the hand, 30 Hz (small preset 64x64)
``force_torque``       (6,)        float32 wrist wrench [N, Nm], sensor frame, hand weight
                                   compensated, 250 Hz
``proprio``            (7,)        float32 [TCP x, y, z, gripper width, commanded-target
                                   lead dx, dy, dz], 250 Hz
``action``             (4,)        float32 [dx, dy, dz, grip], 75 Hz (per-tick TCP target
                                   move, clipped to 1 cm per axis; grip -1 open .. +1 closed,
                                   values between open the fingers proportionally)
=====================  ==========  ======================================================

Success is judged from simulator state (tolerances in :mod:`mrest.envs.suites.precise_fixtures`).
Physics: 1.33 ms step, elliptic cones, ``impratio=10`` (see
:mod:`mrest.envs.suites.precise_scene`).

Ids: ``mrest/Precise-v0`` (all tasks) and one per task (``mrest/PreciseInsertPeg-v0``,
``mrest/PrecisePickLift-v0``, ``mrest/PreciseShapeSort-v0``, ``mrest/PreciseUsbOut-v0``);
kwargs: ``preset`` (``"small"`` / ``"full"``), ``split``, ``task`` or ``tasks``,
``render_mode``, a full ``config``, or any :class:`PreciseConfig` field as an override.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from mrest.envs.suites.franka_table import FrankaTableEnv, franka_sensor_specs
from mrest.envs.suites.precise_config import PreciseConfig, make_config
from mrest.envs.suites.precise_tasks import SPLITS, TASKS, PreciseEpisode, sample_episode
from mrest.streams import StageSpec

TASK_IDS = {"insert_peg": "InsertPeg", "pick_lift": "PickLift", "shape_sort": "ShapeSort",
            "usb_out": "UsbOut"}


def default_stages() -> tuple[StageSpec, ...]:
    """MResT's three stages over MT-Precise's streams (slow 5 Hz, mid 20 Hz, fast 75 Hz), as
    MT-Coarse's: the paper runs the same chain on both suites."""
    return (
        StageSpec("slow", 5.0, streams=("third_person_rgb",)),
        StageSpec("mid", 20.0, streams=("wrist_rgb",), upstream=("slow",)),
        StageSpec("fast", 75.0, streams=("force_torque", "proprio"), upstream=("mid",)),
    )


def sensor_specs(cfg: PreciseConfig):
    return franka_sensor_specs(cfg)  # MT-Coarse's names, shapes, dtypes and rates


class PreciseEnv(FrankaTableEnv):
    """The MT-Precise Gymnasium environment (see the module docstring)."""

    suite_name = "precise"
    suite_version = "0.1"
    default_env_id = "mrest/Precise-v0"
    config_type = PreciseConfig

    def __init__(self, preset: str = "small", split: str | None = None,
                 tasks: tuple[str, ...] | None = None, task: str | None = None,
                 render_mode: str | None = None, config: PreciseConfig | None = None,
                 **overrides: Any):
        cfg = config or make_config(preset, **overrides)
        if split is not None:
            cfg = replace(cfg, split=split)
        if task is not None:
            tasks = (task,)
        if tasks is not None:
            cfg = replace(cfg, tasks=tuple(tasks))  # PreciseConfig checks the names
        super().__init__(cfg, render_mode)
        self.episode: PreciseEpisode | None = None

    def _build_sim(self):
        from mrest.envs.suites.precise_sim import PreciseSim

        return PreciseSim(self.cfg)

    def _sample_episode(self, rng: np.random.Generator, split: str,
                        tasks: tuple[str, ...]) -> PreciseEpisode:
        return sample_episode(rng, split, tasks, self.cfg.n_distractors)

    def _object_pos(self) -> np.ndarray:
        return self.sim.data.xpos[self.sim.scene.fixture.target_body(self.episode)]

    def is_success(self) -> bool:
        return self.episode is not None and self.sim.is_success()

    def privileged_state(self) -> dict[str, Any]:
        """TCP, commanded target, gripper, pad contacts and the task's object and goal poses."""
        return self.sim.privileged_state()

    def default_stages(self) -> tuple[StageSpec, ...]:
        return default_stages()


def make_expert(env: PreciseEnv):
    from mrest.envs.experts.precise import PreciseExpert

    return PreciseExpert()


def _suite_info():
    from mrest.envs.suites import SuiteInfo

    ids: dict[str, dict[str, Any]] = {"mrest/Precise-v0": {}}
    ids.update({f"mrest/Precise{name}-v0": {"tasks": (task,)} for task, name in TASK_IDS.items()})
    return SuiteInfo(
        name="precise",
        env_entry="mrest.envs.suites.precise:PreciseEnv",
        expert_entry="mrest.envs.suites.precise:make_expert",
        stages_entry="mrest.envs.suites.precise:default_stages",
        env_ids=ids,
        tasks=TASKS,
        splits=SPLITS,
        max_episode_steps=None,
        description="Franka precision tasks: ring onto a peg, small pick, shape sorter, USB out",
    )


SUITE = _suite_info()
