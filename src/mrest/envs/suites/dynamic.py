"""MT-Dynamic: a ballbot mobile manipulator that picks up a tall, light block on the move.

The robot (``mrest.envs.robot.ballbot``) balances on one ball under an always-on LQR at the
physics rate (750 Hz), starts out of reach of a table holding two blocks, and must roll up and
pick the block named by the instruction. The blocks topple when pushed, so the contact has to
be caught within milliseconds: this is the suite where multi-*temporal* resolution matters.

Streams (capture times are int64 ns of sim time from episode start):

==================  ===========  =======  ===============================================
name                shape        rate     content
==================  ===========  =======  ===============================================
third_person_rgb    (H, W, 3) u8 30 Hz    static camera beyond the table: the blocks in
                                          front, the approaching robot behind them
turret_rgb          (H, W, 3) u8 30 Hz    first-person camera on the body, pitched so the
                                          blocks are out of view at the start
force_torque        (6,) f32     250 Hz   wrist wrench in the wrist frame: fx fy fz tx ty tz
proprio             (15,) f32    250 Hz   see :data:`PROPRIO_LAYOUT`
action              (6,) f32     75 Hz    see :data:`ACTION_LAYOUT`
==================  ===========  =======  ===============================================

Default policy stages (:func:`default_stages`): slow 5 Hz (third person), mid 20 Hz (turret,
upstream slow), fast 75 Hz (force-torque + proprio, upstream mid).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np

from mrest.envs.base import MultiRateEnv, action_stream_spec, suite_preset
from mrest.envs.experts.dynamic_eval import DynamicEnvExpert
from mrest.envs.robot.ballbot_task import (
    COLOURS,
    TABLE_VIEW_POS,
    TABLE_VIEW_TARGET,
    BallbotPickSim,
    DynamicTaskConfig,
    draw_layout,
)
from mrest.envs.suites import SuiteInfo
from mrest.streams import StageSpec, StreamKind, StreamSpec

ENV_ID = "mrest/Dynamic-v0"
FT_HISTORY = 64
"""Force-torque samples kept for ``privileged_state()["force_torque_recent"]`` (256 ms)."""
SUITE_NAME = "dynamic"
TASKS = ("pick_block",)
"""One task; the instruction names the block's colour ("pick up the red block")."""

PROPRIO_LAYOUT: tuple[tuple[str, int], ...] = (
    ("ee_pos", 3),          # world grasp-point position (m)
    ("ee_vel", 3),          # world grasp-point velocity (m/s)
    ("gripper_width", 1),   # distance between the finger pads (m)
    ("base_pos", 2),        # world ball-centre x, y (m)
    ("base_vel", 2),        # ball-centre velocity x, y (m/s)
    ("tilt", 2),            # torso roll, pitch (rad)
    ("tilt_rate", 2),       # torso roll, pitch rates (rad/s)
)
"""Name and width of each slice of the ``proprio`` vector, in order."""
PROPRIO_DIM = sum(w for _, w in PROPRIO_LAYOUT)

ACTION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("ee_vel", 3),    # world-frame end-effector target velocity (m/s), |.| <= 0.8
    ("base_vel", 2),  # base velocity command to the balance controller (m/s), |.| <= 0.8
    ("grip", 1),      # -1 open ... 1 closed
)
"""Task-space action, held until the next control tick; the balancing LQR and the arm's
task-space controller turn it into ball torques and arm forces at every physics step."""
ACTION_DIM = sum(w for _, w in ACTION_LAYOUT)

PRESETS: dict[str, tuple[int, int]] = {"small": (96, 96), "full": (224, 224)}
"""Camera image size (H, W) of both cameras per suite preset (``mrest.envs.base.SUITE_PRESETS``;
``cpu`` / ``paper`` are their earlier names)."""

SPLIT_COLOURS: dict[str, tuple[str, ...]] = {
    "train": ("red", "blue"),
    "heldout-visual": ("green", "yellow", "purple", "orange"),
    "heldout-geometry": ("red", "blue"),
}
"""Block colours per split: held-out colours are never seen in training."""
SPLIT_BLOCK_HALF: dict[str, tuple[float, float, float]] = {
    "heldout-geometry": (0.018, 0.018, 0.065),
}
"""Block half sizes that differ from the train ones (thinner and taller: held-out shape)."""


def default_stages() -> tuple[StageSpec, ...]:
    """The suite's default policy stages: slow 5 Hz, mid 20 Hz, fast 75 Hz."""
    return (
        StageSpec("slow", 5.0, ("third_person_rgb",)),
        StageSpec("mid", 20.0, ("turret_rgb",), ("slow",)),
        StageSpec("fast", 75.0, ("force_torque", "proprio"), ("mid",)),
    )


@dataclass(frozen=True)
class DynamicEnvConfig:
    """Options of the MT-Dynamic environment."""

    task: DynamicTaskConfig = field(default_factory=lambda: DynamicTaskConfig(
        third_person_pos=TABLE_VIEW_POS, third_person_target=TABLE_VIEW_TARGET))
    """Scene, randomisation and robot parameters. The suite's camera is the table view
    (version 2); a recording of version 1 has no camera fields, and rebuilds with
    :class:`DynamicTaskConfig`'s own defaults: the side view it was made with."""
    control_hz: float = 75.0
    """Rate of ``step()``."""
    camera_hz: float = 30.0
    """Rate of both cameras."""
    sensor_hz: float = 250.0
    """Rate of force-torque and proprioception."""


def sensor_specs(cfg: DynamicEnvConfig) -> dict[str, StreamSpec]:
    h, w = cfg.task.image_size
    return {
        "third_person_rgb": StreamSpec("third_person_rgb", StreamKind.RGB, (h, w, 3), "uint8",
                                       cfg.camera_hz),
        "turret_rgb": StreamSpec("turret_rgb", StreamKind.RGB, (h, w, 3), "uint8",
                                 cfg.camera_hz),
        "force_torque": StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32",
                                   cfg.sensor_hz),
        "proprio": StreamSpec("proprio", StreamKind.PROPRIO, (PROPRIO_DIM,), "float32",
                              cfg.sensor_hz),
    }


class DynamicEnv(MultiRateEnv):
    """The MT-Dynamic Gymnasium environment (registered as ``mrest/Dynamic-v0``)."""

    suite_name = SUITE_NAME
    suite_version = "2"  # 2: the third-person camera looks across the blocks (TABLE_VIEW_POS)
    config_type = DynamicEnvConfig

    def __init__(self, preset: str = "small", task: str = TASKS[0], split: str = "train",
                 render_mode: str | None = None, image_size: tuple[int, int] | None = None,
                 episode_s: float | None = None, config: DynamicEnvConfig | None = None):
        preset = suite_preset(preset)
        if task not in TASKS:
            raise ValueError(f"unknown MT-Dynamic task {task!r}; tasks: {', '.join(TASKS)}")
        if split not in SPLIT_COLOURS:
            raise ValueError(f"unknown split {split!r}; splits: {', '.join(SPLIT_COLOURS)}")
        cfg = config or DynamicEnvConfig()
        tcfg = cfg.task
        if config is None or image_size is not None:
            size = image_size or PRESETS[preset]
            tcfg = replace(tcfg, image_size=(int(size[0]), int(size[1])))
        if episode_s is not None:
            tcfg = replace(tcfg, episode_s=float(episode_s))
        if split in SPLIT_BLOCK_HALF:
            tcfg = replace(tcfg, block_half=SPLIT_BLOCK_HALF[split])
        self.cfg = replace(cfg, task=tcfg)
        self.task, self.split = task, split
        super().__init__(
            sensor_specs=sensor_specs(self.cfg),
            action_spec=action_stream_spec(ACTION_DIM, self.cfg.control_hz),
            action_space=_action_space(tcfg),
            control_hz=self.cfg.control_hz, physics_hz=tcfg.physics_hz,
            episode_s=tcfg.episode_s, render_mode=render_mode)
        self.sim = BallbotPickSim(tcfg)
        self._renderer: Any = None
        self._last_ft = np.zeros(6, dtype=np.float32)
        self._last_ft_t_ns = -1
        # the last FT_HISTORY force-torque samples, for experts with a history window
        self._ft_recent = np.zeros((FT_HISTORY, 6), dtype=np.float32)
        self._ft_recent_t = np.full(FT_HISTORY, -1, dtype=np.int64)
        self._success_since_ns: int | None = None
        self._first_touch_ns: int | None = None

    # ------------------------------------------------------------------ episode

    def _new_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        self.layout = draw_layout(self.cfg.task, rng, SPLIT_COLOURS[self.split])
        self.sim.reset(self.layout)
        self.instruction = self.layout.instruction
        self._last_ft = self.sim.force_torque().astype(np.float32)
        self._last_ft_t_ns = 0
        self._ft_recent[:] = 0.0
        self._ft_recent_t[:] = -1
        self._success_since_ns = None
        self._first_touch_ns = None

    def _set_action(self, action: np.ndarray) -> None:
        self.sim.command(action[0:3], action[3:5], (float(action[5]) + 1.0) / 2.0)

    def _physics_step(self, fresh: bool) -> None:
        self.sim.physics_step()
        # ground truth for the benchmarks, at physics resolution (readouts are start-of-step)
        if self._first_touch_ns is None and self.sim.hand_touches(self.layout.target):
            self._first_touch_ns = self.grid_time_ns(self._n)

    def _refresh(self) -> None:
        self.sim.forward()

    def _read(self, stream: str) -> np.ndarray:
        if stream == "force_torque":
            self._last_ft = self.sim.force_torque().astype(np.float32)
            self._last_ft_t_ns = self.grid_time_ns(self._n)
            self._ft_recent = np.roll(self._ft_recent, -1, axis=0)
            self._ft_recent_t = np.roll(self._ft_recent_t, -1)
            self._ft_recent[-1], self._ft_recent_t[-1] = self._last_ft, self._last_ft_t_ns
            return self._last_ft
        if stream == "proprio":
            return self._proprio()
        h, w = self.cfg.task.image_size
        cam = "third_person" if stream == "third_person_rgb" else "turret"
        return self._render(cam, h, w)

    def _proprio(self) -> np.ndarray:
        s = self.sim
        return np.concatenate([s.ee_pos(), s.ee_vel(), [s.gripper_width()], s.ball_xy(),
                               s.base_vel(), s.tilt(), s.tilt_rate()]).astype(np.float32)

    def _render(self, camera: str, h: int, w: int) -> np.ndarray:
        if self._renderer is None:
            from mrest.envs.render import MultiCameraRenderer

            self._renderer = MultiCameraRenderer(self.sim.model)
        return self._renderer.render(self.sim.data, camera, h, w)

    def _render_frame(self) -> np.ndarray:
        h, w = self.cfg.task.image_size
        return self._render("third_person", h, w)

    # ------------------------------------------------------------------ task

    def is_success(self) -> bool:
        """Target block lifted, upright and in the gripper for ``hold_s`` (at control ticks)."""
        t = self.time_ns
        if not self.sim.success_now():
            self._success_since_ns = None
            return False
        if self._success_since_ns is None:
            self._success_since_ns = t
        return (t - self._success_since_ns) / 1e9 >= self.cfg.task.hold_s

    def privileged_state(self) -> dict[str, Any]:
        s = self.sim
        target = self.layout.target
        return {
            "t_s": self.time_ns / 1e9,
            "force_torque": self._last_ft.copy(),
            "force_torque_t_ns": self._last_ft_t_ns,
            "force_torque_recent": self._ft_recent.copy(),
            "force_torque_recent_t_ns": self._ft_recent_t.copy(),
            "ee_pos": s.ee_pos(), "ball_pos": s.ball_pos(), "base_vel": s.base_vel(),
            "tilt": s.tilt(), "gripper_width": s.gripper_width(),
            "block_pos": np.stack([s.block_pos(0), s.block_pos(1)]),
            "block_tilt_deg": np.array([s.block_tilt_deg(0), s.block_tilt_deg(1)]),
            "target": target, "target_block_pos": s.block_pos(target),
            "hand_touches_target": s.hand_touches(target),
            "first_touch_s": (None if self._first_touch_ns is None
                              else self._first_touch_ns / 1e9),
            "robot_fell": s.fallen(),
        }

    def default_stages(self) -> tuple[StageSpec, ...]:
        return default_stages()

    def task_config(self) -> dict[str, Any]:
        return asdict(self.cfg)

    def episode_meta(self) -> dict[str, Any]:
        lay = self.layout
        # ``objects`` (the named block first) and ``target_moved_ns`` in MT-Coarse's schema,
        # for the training-only keypoint labels (mrest.train.keypoint_labels): a block stands
        # still until the hand first touches it, so its start position holds for every image
        # taken before that (a conservative bound: touching is not yet moving)
        order = [lay.target, 1 - lay.target]
        objects = [{"name": f"{lay.colours[i]} block", "colour": lay.colours[i],
                    "pose": [*lay.block_xy[i], 0.0]} for i in order]
        return {**super().episode_meta(), "start_xy": list(lay.start_xy),
                "block_xy": [list(b) for b in lay.block_xy], "colours": list(lay.colours),
                "target": lay.target, "colour_names": sorted(COLOURS), "objects": objects,
                "target_moved_ns": self._first_touch_ns}

    def suite_metadata(self) -> dict[str, Any]:
        # the grasp point's world (x, y) in proprio, which training relates to the named
        # block (the turret camera's auxiliary offset label, mrest.train.data)
        return {**super().suite_metadata(), "tcp_xy": {"stream": "proprio", "index": [0, 1]}}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


def _action_space(cfg: DynamicTaskConfig) -> gym.spaces.Box:
    hi = np.array([cfg.max_ee_speed] * 3 + [cfg.max_base_speed] * 2 + [1.0], dtype=np.float32)
    return gym.spaces.Box(-hi, hi, dtype=np.float32)



def make_expert(env: DynamicEnv) -> DynamicEnvExpert:
    """The suite's scripted expert (full-rate contact reaction)."""
    return DynamicEnvExpert()


SUITE = SuiteInfo(
    name=SUITE_NAME,
    env_entry="mrest.envs.suites.dynamic:DynamicEnv",
    expert_entry="mrest.envs.suites.dynamic:make_expert",
    stages_entry="mrest.envs.suites.dynamic:default_stages",
    env_ids={ENV_ID: {}},
    tasks=TASKS,
    splits=tuple(SPLIT_COLOURS),
    max_episode_steps=None,
    description="ballbot mobile manipulator picking up a tall, light block on the move",
)
