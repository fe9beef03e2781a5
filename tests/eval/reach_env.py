"""Tiny real ``MultiRateEnv`` suites for evaluation tests: a point that must reach a goal.

No MuJoCo, so rollouts cost milliseconds; success depends on the policy's actions.

* ``reach-test`` has the MT-Coarse stream layout at 32 px (``staged_convnet.coarse_like_streams``)
  so the runtime tests' ``StagedConvNet`` runs on it;
* ``synthetic`` has the streams of ``mrest.data.synthetic`` (proprio 8, action 7) so a real
  checkpoint trained by ``mrest.train`` on a synthetic dataset can be evaluated on it.

Both register with ``mrest.envs.suites`` when this module is imported -- also in spawned eval
workers, which import it when they unpickle a policy factory defined here.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from staged_convnet import coarse_like_streams

from mrest.envs.base import MultiRateEnv, action_stream_spec
from mrest.streams import StageSpec, StreamKind, StreamSpec

TASKS = ("reach-left", "reach-right")
SUITE = "reach-test"
SYNTHETIC_TASKS = ("pick", "push", "stack")


class ReachEnv(MultiRateEnv):
    suite_name = SUITE
    tasks: tuple[str, ...] = TASKS
    proprio_dim = 4
    action_dim = 4

    def __init__(self, task: str | None = None, split: str = "train", episode_s: float = 0.4,
                 image: int = 32, render_mode: str | None = None):
        streams = self.streams(image)
        super().__init__(streams, action_stream_spec(self.action_dim, 75.0),
                         gym.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32),
                         control_hz=75.0, physics_hz=750.0, episode_s=episode_s,
                         terminate_on_success=False, render_mode=render_mode)
        if task is not None and task not in self.tasks:
            raise ValueError(f"unknown task {task!r}")
        self.task, self.split, self.image = task or self.tasks[0], split, image
        self.pos = np.zeros(2)
        self.vel = np.zeros(2)
        self.goal = np.zeros(2)
        self._action = np.zeros(self.action_dim, np.float32)

    def streams(self, image: int) -> dict[str, StreamSpec]:
        s = coarse_like_streams(image)
        s["proprio"] = StreamSpec("proprio", StreamKind.PROPRIO, (self.proprio_dim,), "float32",
                                  250.0)
        return s

    def _new_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        side = -1.0 if self.task == self.tasks[0] else 1.0
        self.pos = rng.uniform(-0.2, 0.2, 2)
        self.goal = np.array([side * 0.5, rng.uniform(-0.3, 0.3)])
        self.vel = np.zeros(2)
        self.instruction = f"{self.task}: reach the {'left' if side < 0 else 'right'} goal"
        self._action = np.zeros(self.action_dim, np.float32)

    def _set_action(self, action: np.ndarray) -> None:
        self._action = action

    def _physics_step(self, fresh: bool) -> None:
        self.vel = 2.0 * self._action[:2].astype(np.float64)
        self.pos = np.clip(self.pos + self.vel / self.physics_hz, -1, 1)

    def _refresh(self) -> None:
        pass

    def _draw(self, zoom: float) -> np.ndarray:
        img = np.full((self.image, self.image, 3), 40, np.uint8)
        for p, colour in ((self.goal, (40, 200, 40)), (self.pos, (220, 60, 60))):
            c = ((p * zoom + 1) / 2 * (self.image - 1)).round().astype(int).clip(0, self.image - 1)
            img[max(c[1] - 1, 0): c[1] + 2, max(c[0] - 1, 0): c[0] + 2] = colour
        return img

    def _read(self, stream: str) -> np.ndarray:
        if stream == "third_person_rgb":
            return self._draw(1.0)
        if stream == "wrist_rgb":
            return self._draw(0.5)
        if stream == "force_torque":
            return np.concatenate([self.vel, np.zeros(4)]).astype(np.float32)
        pad = np.zeros(self.proprio_dim - 4)
        return np.concatenate([self.pos, self.goal - self.pos, pad]).astype(np.float32)

    def is_success(self) -> bool:
        return bool(np.linalg.norm(self.pos - self.goal) < 0.5)

    def privileged_state(self) -> dict[str, Any]:
        return {"pos": self.pos.copy(), "goal": self.goal.copy()}

    def default_stages(self) -> tuple[StageSpec, ...]:
        from staged_convnet import default_stages

        return default_stages()

    def _render_frame(self) -> np.ndarray:
        return self._draw(1.0)


class SyntheticReachEnv(ReachEnv):
    """The reach task over the stream layout of ``mrest.data.synthetic``."""

    suite_name = "synthetic"
    tasks = SYNTHETIC_TASKS
    proprio_dim = 8
    action_dim = 7


def _register() -> None:
    from mrest.envs.suites import SUITES, SuiteInfo, register_suite

    splits = ("train", "heldout-visual", "heldout-geometry")
    for name, cls, tasks in ((SUITE, "ReachEnv", TASKS),
                             ("synthetic", "SyntheticReachEnv", SYNTHETIC_TASKS)):
        if name not in SUITES:
            register_suite(SuiteInfo(name=name, env_entry=f"reach_env:{cls}",
                                     expert_entry="reach_env:no_expert",
                                     stages_entry="staged_convnet:default_stages", tasks=tasks,
                                     splits=splits))


_register()


def make_policy(seed: int = 0):
    """Picklable policy factory: the same weights in every process."""
    import torch
    from staged_convnet import StagedConvNet

    torch.manual_seed(seed)
    return StagedConvNet().eval()


def make_leftward_policy():
    """The same network biased to move left: solves reach-left, fails reach-right."""
    import torch

    policy = make_policy(0)
    with torch.no_grad():
        policy.fast_net[-1].bias[0] = -1.0
    return policy


class NamedPolicyFactory:
    """Picklable factory that names its method and training seed (as a checkpoint would)."""

    def __init__(self, method: str, train_seed: int, leftward: float = 0.0):
        self.method, self.train_seed, self.leftward = method, train_seed, leftward

    def __call__(self):
        import torch

        policy = make_policy(self.train_seed)
        with torch.no_grad():
            policy.fast_net[-1].bias[0] -= self.leftward
        return policy
