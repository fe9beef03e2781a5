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

from dataclasses import asdict, replace
from typing import Any

import gymnasium as gym
import numpy as np

from mrest.envs.base import MultiRateEnv, action_stream_spec
from mrest.envs.objects import SPLITS
from mrest.envs.suites.coarse_config import CoarseConfig, make_config
from mrest.envs.suites.coarse_sim import PROPRIO_DIM
from mrest.envs.suites.coarse_tasks import (
    PICK_UP_HEIGHT,
    TASKS,
    CoarseEpisode,
    in_receptacle,
    pushed_enough,
    sample_episode,
)
from mrest.streams import StageSpec, StreamKind, StreamSpec, TargetLead

TARGET_MOVED_M = 0.005
"""Displacement (m) of the named object from its start that counts as moved."""


def default_stages() -> tuple[StageSpec, ...]:
    """MResT's three stages over MT-Coarse's streams (slow 5 Hz, mid 20 Hz, fast 75 Hz)."""
    return (
        StageSpec("slow", 5.0, streams=("third_person_rgb",)),
        StageSpec("mid", 20.0, streams=("wrist_rgb",), upstream=("slow",)),
        StageSpec("fast", 75.0, streams=("force_torque", "proprio"), upstream=("mid",)),
    )


def sensor_specs(cfg: CoarseConfig) -> dict[str, StreamSpec]:
    return {
        "third_person_rgb": StreamSpec("third_person_rgb", StreamKind.RGB,
                                       (*cfg.third_person_size, 3), "uint8", cfg.camera_hz),
        "wrist_rgb": StreamSpec("wrist_rgb", StreamKind.RGB, (*cfg.wrist_size, 3), "uint8",
                                cfg.camera_hz),
        "force_torque": StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32",
                                   cfg.force_torque_hz),
        "proprio": StreamSpec("proprio", StreamKind.PROPRIO, (PROPRIO_DIM,), "float32",
                              cfg.proprio_hz),
    }


class CoarseEnv(MultiRateEnv):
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
        self.cfg = cfg
        d = cfg.max_delta
        super().__init__(
            sensor_specs(cfg), action_stream_spec(4, cfg.control_hz),
            gym.spaces.Box(np.array([-d, -d, -d, -1.0], np.float32),
                           np.array([d, d, d, 1.0], np.float32), dtype=np.float32),
            cfg.control_hz, cfg.physics_hz, cfg.episode_s, cfg.terminate_on_success,
            render_mode)
        self.metadata = {**self.metadata, "render_fps": cfg.camera_hz}
        self._sim: Any = None  # built lazily: check_env and registries construct envs freely
        self.episode: CoarseEpisode | None = None

    # ------------------------------------------------------------------ simulation

    @property
    def sim(self):
        """The :class:`mrest.envs.suites.coarse_sim.CoarseSim` (MuJoCo model, robot, cameras)."""
        if self._sim is None:
            from mrest.envs.suites.coarse_sim import CoarseSim

            self._sim = CoarseSim(self.cfg)
        return self._sim

    def _new_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        split = options.get("split", self.cfg.split)
        tasks = tuple(options.get("tasks", self.cfg.tasks))
        self.episode = sample_episode(rng, split, tasks, self.cfg.n_distractors)
        self.sim.start_episode(self.episode)
        self._target_start = self.sim.scene.slot_pose(0)[0].copy()
        self._target_moved_ns: int | None = None
        self.instruction, self.task, self.split = (self.episode.instruction, self.episode.task,
                                                   self.episode.split)

    def _set_action(self, action: np.ndarray) -> None:
        self.sim.set_action(action)

    def _physics_step(self, fresh: bool) -> None:
        self._sim.physics_step(fresh)  # built by reset(), which always comes first

    def _refresh(self) -> None:
        self.sim.refresh()

    def _read(self, stream: str) -> np.ndarray:
        return self.sim.read(stream)

    def _render_frame(self) -> np.ndarray:
        s = self.cfg.render_size
        return self.sim.render_camera("third_person", s, s)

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

    def _after_tick(self) -> None:
        if self._target_moved_ns is None:
            pos, _ = self.sim.scene.slot_pose(0)
            if float(np.linalg.norm(pos - self._target_start)) > TARGET_MOVED_M:
                self._target_moved_ns = int(self.time_ns)

    def privileged_state(self) -> dict[str, Any]:
        """Target object pose, its geometry, goal location, TCP, commanded target, gripper."""
        return self.sim.privileged_state(self.episode)

    def default_stages(self) -> tuple[StageSpec, ...]:
        return default_stages()

    def task_config(self) -> dict[str, Any]:
        return asdict(self.cfg)

    def suite_metadata(self) -> dict[str, Any]:
        # which proprio dims are the TCP's world (x, y): training relates keypoints to the hand
        # and which carry the commanded target's lead (target-relative actions, TargetLead)
        lead = TargetLead("proprio", (4, 5, 6), (0, 1, 2), self.cfg.max_lead)
        return {**super().suite_metadata(), "tcp_xy": {"stream": "proprio", "index": [0, 1]},
                "target_lead": lead.to_dict()}

    def episode_meta(self) -> dict[str, Any]:
        if self.episode is None:
            return {}
        # when the named object first left its start pose: until then its start position is
        # where it is (auxiliary keypoint labels, mrest.train.keypoint_labels)
        return {**self.episode.to_dict(), "target_moved_ns": self._target_moved_ns}

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None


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
