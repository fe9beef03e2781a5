"""What MT-Coarse and MT-Precise share: a Franka at a table with MT-Coarse's streams and action.

Both suites run the same robot, cameras, sensor rates and action convention (``[dx, dy, dz,
grip]`` moves of the commanded TCP target at the control rate), build their simulation lazily,
record when the task's object first moved (training's auxiliary keypoint labels keep its start
position until then), and describe their proprioception the same way (the TCP's world (x, y) and
the commanded target's lead). A suite supplies its config, its simulation class, how it samples
an episode and where its object is; success and privileged state stay the suite's own.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np

from mrest.envs.base import MultiRateEnv, action_stream_spec
from mrest.streams import StreamKind, StreamSpec, TargetLead

OBJECT_MOVED_M = 0.005
"""Displacement (m) of the task's object from its start that counts as moved."""

PROPRIO_DIM = 7
"""[TCP x, y, z, gripper width, commanded-target lead dx, dy, dz]."""


def franka_sensor_specs(cfg: Any) -> dict[str, StreamSpec]:
    """The four sensor streams of a Franka-table suite config (cameras, force-torque, proprio)."""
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


class FrankaTableEnv(MultiRateEnv):
    """Base of the Franka-table suites (see the module docstring). Subclasses set
    ``suite_name`` and the other class attributes of :class:`MultiRateEnv` and implement the
    abstract methods here and in :class:`MultiRateEnv` that this class leaves open
    (``is_success``, ``privileged_state``, ``default_stages``)."""

    def __init__(self, cfg: Any, render_mode: str | None):
        self.cfg = cfg
        d = cfg.max_delta
        super().__init__(
            franka_sensor_specs(cfg), action_stream_spec(4, cfg.control_hz),
            gym.spaces.Box(np.array([-d, -d, -d, -1.0], np.float32),
                           np.array([d, d, d, 1.0], np.float32), dtype=np.float32),
            cfg.control_hz, cfg.physics_hz, cfg.episode_s, cfg.terminate_on_success,
            render_mode)
        self.metadata = {**self.metadata, "render_fps": cfg.camera_hz}
        self._sim: Any = None  # built lazily: check_env and registries construct envs freely
        self.episode: Any = None
        self._object_start = np.zeros(3)
        self._object_moved_ns: int | None = None

    # ------------------------------------------------------------------ what a suite supplies

    @abstractmethod
    def _build_sim(self) -> Any:
        """The suite's simulation (MuJoCo model, robot, cameras) for ``self.cfg``
        (``CoarseSim``, ``PreciseSim``)."""

    @abstractmethod
    def _sample_episode(self, rng: np.random.Generator, split: str,
                        tasks: tuple[str, ...]) -> Any:
        """One episode description (task, objects, instruction) of the suite."""

    @abstractmethod
    def _object_pos(self) -> np.ndarray:
        """(3,) world position of the task's object (whose first move is recorded)."""

    # ------------------------------------------------------------------ simulation

    @property
    def sim(self) -> Any:
        """The suite's simulation object, built on first use."""
        if self._sim is None:
            self._sim = self._build_sim()
        return self._sim

    def _new_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        split = options.get("split", self.cfg.split)
        tasks = tuple(options.get("tasks", self.cfg.tasks))
        self.episode = self._sample_episode(rng, split, tasks)
        self.sim.start_episode(self.episode)
        self.instruction, self.task, self.split = (self.episode.instruction, self.episode.task,
                                                   self.episode.split)
        self._object_start = self._object_pos().copy()
        self._object_moved_ns = None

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

    def _after_tick(self) -> None:
        if self._object_moved_ns is None and float(np.linalg.norm(
                self._object_pos() - self._object_start)) > OBJECT_MOVED_M:
            self._object_moved_ns = int(self.time_ns)

    # ------------------------------------------------------------------ records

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
        # when the task's object first left its start pose: until then its start position is
        # where it is (auxiliary keypoint labels, mrest.train.keypoint_labels)
        return {**self.episode.to_dict(), "target_moved_ns": self._object_moved_ns}

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None
