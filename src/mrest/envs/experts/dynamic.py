"""Scripted expert of MT-Dynamic: roll up, dash at the block, catch the contact, lift.

It plans on privileged state (block and robot poses) but detects contact only through the
wrist force-torque signal: the last few centimetres are a guarded move at ``dash_speed``, and
when the wrench departs from its tare the expert stops the hand (world frame) and the base and
closes the gripper. How quickly that happens decides whether the light, tall block is caught
upright or pushed over, which is what the reaction-rate benchmark measures.

Action layout (float32, 6): ``[ee_vx, ee_vy, ee_vz, base_vx, base_vy, grip]`` -- world-frame
end-effector target velocity (m/s), base velocity command (m/s), gripper in [-1 open, 1 closed].
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


@dataclass(frozen=True)
class DynamicExpertConfig:
    """Gains and thresholds of the scripted dynamic pick-up expert."""

    dash_speed: float = 0.45
    """Closing speed of the hand during the guarded move onto the block (m/s)."""
    standoff: float = 0.10
    """The guarded move starts with the grasp point this far behind the block centre (m)."""
    grasp_reach: float = 0.42
    """Forward ee offset from the ball centre at the grasp; sets where the base heads (m)."""
    grasp_above_centre: float = 0.02
    """Grasp height above the block centre (m)."""
    contact_force: float = 1.5
    """Deviation of the wrist force from its tare that counts as contact (N)."""
    dash_ramp_s: float = 0.08
    """The guarded move ramps up to ``dash_speed`` over this time (s)."""
    cruise_settle_s: float = 0.06
    """The guarded move tares the sensor and starts watching for contact this long after it
    commanded full speed (s): the hand's own acceleration reads as a force."""
    grasp_s: float = 0.12
    """Time between closing the gripper and starting to lift (s)."""
    lift_speed: float = 0.25
    """Upward ee speed while lifting (m/s)."""
    lift_height: float = 0.12
    """How far the block is lifted (m)."""
    kp_ee: float = 6.0
    """Proportional gain of the ee towards its pre-grasp point (1/s)."""
    kp_base: float = 1.5
    """Proportional gain of the base towards its grasp position (1/s)."""
    max_base_speed: float = 0.45
    """Base speed limit used by the expert (m/s)."""
    max_ee_speed: float = 0.5
    """Ee speed limit outside the guarded move (m/s)."""
    align_tol: float = 0.012
    """The guarded move starts once the ee is this close to its pre-grasp point (m)."""


class Phase(Enum):
    APPROACH = "approach"
    DASH = "dash"
    GRASP = "grasp"
    LIFT = "lift"
    HOLD = "hold"


@dataclass(frozen=True)
class ExpertObservation:
    """What the expert reads at one update: sensors plus privileged state."""

    t_s: float
    """Capture time of the observation (s from episode start)."""
    force_torque: np.ndarray
    """(6,) wrist wrench, force first (N, N m)."""
    ee_pos: np.ndarray
    """(3,) world end-effector (grasp point) position (m)."""
    ball_pos: np.ndarray
    """(3,) world ball-centre position (m)."""
    target_block_pos: np.ndarray
    """(3,) world centre of the block named by the instruction (m); privileged."""
    force_torque_window: np.ndarray | None = None
    """(K, 6) every force-torque sample since the previous update, if the caller keeps a
    history window (a stage with ``history``); None: only the latest sample is seen."""
    force_torque_window_t_s: np.ndarray | None = None
    """(K,) capture times of :attr:`force_torque_window` (s)."""


class DynamicExpert:
    """The scripted expert; call :meth:`reset` per episode and :meth:`act` per update."""

    def __init__(self, cfg: DynamicExpertConfig | None = None):
        self.cfg = cfg or DynamicExpertConfig()
        self.reset()

    def reset(self) -> None:
        self.phase = Phase.APPROACH
        self._tare: np.ndarray | None = None
        self._phase_t = 0.0
        self._cruise_t: float | None = None
        self._grasp_z = 0.0
        self.contact_t: float | None = None
        """Observation time at which contact was detected (None before)."""

    def _enter(self, phase: Phase, t: float) -> None:
        self.phase = phase
        self._phase_t = t

    def in_contact(self, obs: ExpertObservation) -> bool:
        """Guarded-move contact test: only while cruising, against the tare taken then."""
        if self.phase is not Phase.DASH or self._cruise_t is None:
            return False
        armed_at = self._cruise_t + self.cfg.cruise_settle_s
        if obs.t_s < armed_at:
            return False
        force = obs.force_torque[:3]
        if self._tare is None:
            self._tare = force.copy()
        window = force[None]
        if obs.force_torque_window is not None and obs.force_torque_window_t_s is not None:
            armed = obs.force_torque_window_t_s >= armed_at
            window = np.concatenate([obs.force_torque_window[armed, :3], window])
        dev = np.linalg.norm(window - self._tare, axis=1).max()
        return bool(dev > self.cfg.contact_force)

    def act(self, obs: ExpertObservation) -> np.ndarray:
        c = self.cfg
        block = obs.target_block_pos
        grasp_z = block[2] + c.grasp_above_centre
        touched = self.in_contact(obs)
        base_goal = np.array([block[0] - c.grasp_reach, block[1]])
        base_vel = np.clip(c.kp_base * (base_goal - obs.ball_pos[:2]), -c.max_base_speed,
                           c.max_base_speed)
        ee_vel = np.zeros(3)
        grip = -1.0
        if touched:
            self.contact_t = obs.t_s
            self._grasp_z = obs.ee_pos[2]
            self._enter(Phase.GRASP, obs.t_s)
        if self.phase is Phase.APPROACH:
            pre = np.array([block[0] - c.standoff, block[1], grasp_z])
            ee_vel = np.clip(c.kp_ee * (pre - obs.ee_pos), -c.max_ee_speed, c.max_ee_speed)
            if np.linalg.norm(pre - obs.ee_pos) < c.align_tol:
                self._enter(Phase.DASH, obs.t_s)
        if self.phase is Phase.DASH:
            lateral = c.kp_ee * (np.array([block[1], grasp_z]) - obs.ee_pos[1:])
            ramp = min(1.0, (obs.t_s - self._phase_t) / c.dash_ramp_s)
            if ramp >= 1.0 and self._cruise_t is None:
                self._cruise_t = obs.t_s  # full speed is commanded from this update on
            ee_vel = np.array([c.dash_speed * ramp, *np.clip(lateral, -0.1, 0.1)])
        if self.phase is Phase.GRASP:
            base_vel = np.zeros(2)
            grip = 1.0
            if obs.t_s - self._phase_t >= c.grasp_s:
                self._enter(Phase.LIFT, obs.t_s)
        if self.phase is Phase.LIFT:
            base_vel = np.zeros(2)
            grip = 1.0
            ee_vel = np.array([0.0, 0.0, c.lift_speed])
            if obs.ee_pos[2] >= self._grasp_z + c.lift_height:
                self._enter(Phase.HOLD, obs.t_s)
        if self.phase is Phase.HOLD:
            base_vel = np.zeros(2)
            grip = 1.0
        return np.concatenate([ee_vel, base_vel, [grip]]).astype(np.float32)
