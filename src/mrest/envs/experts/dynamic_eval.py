"""The dynamic expert on the Gymnasium env, optionally limited to a slower update rate.

The reaction-rate experiment of MT-Dynamic: :class:`DynamicEnvExpert` with ``update_hz`` below
the control rate refreshes its observations only at ``k / update_hz`` (the first control tick at
or after it) and holds its action in between, as a single-rate policy at that rate would.
It reads the force-torque stream's latest sample captured at or before the update (250 Hz),
through ``env.privileged_state()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mrest.envs.experts.dynamic import DynamicExpert, DynamicExpertConfig, ExpertObservation
from mrest.schedule import tick_time_ns


def observation_from_state(state: dict[str, Any], window_after_ns: int | None = None
                           ) -> ExpertObservation:
    """The expert's view of ``env.privileged_state()``; with ``window_after_ns``, also every
    force-torque sample captured after that time (a history window)."""
    window = window_t = None
    if window_after_ns is not None:
        t = np.asarray(state["force_torque_recent_t_ns"])
        keep = t > window_after_ns
        window = np.asarray(state["force_torque_recent"], dtype=float)[keep]
        window_t = t[keep] / 1e9
    return ExpertObservation(t_s=float(state["t_s"]),
                             force_torque=np.asarray(state["force_torque"], dtype=float),
                             ee_pos=np.asarray(state["ee_pos"], dtype=float),
                             ball_pos=np.asarray(state["ball_pos"], dtype=float),
                             target_block_pos=np.asarray(state["target_block_pos"], dtype=float),
                             force_torque_window=window, force_torque_window_t_s=window_t)


class DynamicEnvExpert:
    """``mrest.envs.base.Expert`` for MT-Dynamic: the scripted expert at ``update_hz``."""

    def __init__(self, cfg: DynamicExpertConfig | None = None, update_hz: float | None = None,
                 ft_window: bool = False):
        self.expert = DynamicExpert(cfg)
        self.update_hz = update_hz
        """None: update at every control tick (the expert proper)."""
        self.ft_window = ft_window
        """Also see every force-torque sample since the previous update, not just the latest
        (a slow policy with a force-torque history window)."""
        self._k = 0
        self._last_update_ns = -1
        self._action = np.zeros(6, dtype=np.float32)

    def reset(self, env: Any) -> None:
        self.expert.reset()
        self._k = 0
        self._last_update_ns = -1

    def act(self, env: Any) -> np.ndarray:
        t_ns = env.unwrapped.time_ns
        if self.update_hz is None or t_ns >= tick_time_ns(self._k, self.update_hz):
            if self.update_hz is not None:
                while tick_time_ns(self._k, self.update_hz) <= t_ns:
                    self._k += 1
            after = self._last_update_ns if self.ft_window else None
            state = env.unwrapped.privileged_state()
            self._action = self.expert.act(observation_from_state(state, after))
            self._last_update_ns = t_ns
        return self._action.copy()


@dataclass(frozen=True)
class ExpertEpisode:
    """Outcome of one expert episode."""

    seed: int
    success: bool
    first_contact_s: float | None
    """Sim time at which the hand first touched the target block (ground truth, physics
    resolution)."""
    detected_s: float | None
    """Time of the observation in which the expert saw the contact."""
    max_block_tilt_deg: float
    robot_fell: bool


def run_expert_episode(env: Any, expert: DynamicEnvExpert, seed: int) -> ExpertEpisode:
    """Roll out one episode of ``env`` (an MT-Dynamic env) with ``expert``."""
    env.reset(seed=seed)
    expert.reset(env)
    max_tilt = 0.0
    success = fell = False
    while True:
        _, _, terminated, truncated, info = env.step(expert.act(env))
        state = env.unwrapped.privileged_state()
        max_tilt = max(max_tilt, float(state["block_tilt_deg"][state["target"]]))
        fell = fell or bool(state["robot_fell"])
        success = success or bool(info["is_success"])
        if terminated or truncated or fell:
            break
    return ExpertEpisode(seed=seed, success=success, first_contact_s=state["first_touch_s"],
                         detected_s=expert.expert.contact_t, max_block_tilt_deg=max_tilt,
                         robot_fell=fell)
