"""Low-level controllers of the ballbot, run at every physics step (>= 500 Hz).

* :class:`BalanceController`: discrete LQR on the linearised ball + torso dynamics (designed
  from ``mujoco.mjd_transitionFD`` on the real model, so the gains match the simulated plant),
  tracking a base-velocity command through an acceleration-limited reference. It is always on.
* :class:`ArmTaskSpaceController`: keeps the end effector at a target given relative to the
  ball centre in world-aligned axes, whatever the torso's lean, by solving the Cartesian arm's
  kinematics exactly each step, and drives the gripper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mrest.envs.robot.ballbot import BallbotConfig

BASE_JOINTS = ("base_x", "base_y", "torso_roll", "torso_pitch")
"""Joints of the balance state; the state is their positions then their velocities."""
ARM_JOINTS = ("arm_x", "arm_y", "arm_z")
FINGER_JOINTS = ("finger_l", "finger_r")


@dataclass(frozen=True)
class BalanceGains:
    """LQR weights of the balance controller (state: x, y, roll, pitch, then rates)."""

    q_pos: float = 100.0
    """Weight on base position error (1/m^2)."""
    q_tilt: float = 400.0
    """Weight on torso lean (1/rad^2)."""
    q_vel: float = 100.0
    """Weight on base velocity error (s^2/m^2)."""
    q_tilt_rate: float = 5.0
    """Weight on lean rate (s^2/rad^2)."""
    r_torque: float = 0.02
    """Weight on ball torque (1/(N m)^2)."""
    max_pos_error: float = 0.1
    """The position reference is kept within this of the base (m), so a lagging base is not
    yanked forward afterwards (anti-windup)."""
    max_accel: float = 1.5
    """Acceleration limit of the velocity reference (m/s^2)."""


def dof_indices(model: mujoco.MjModel, joints: tuple[str, ...]) -> np.ndarray:
    return np.array([model.jnt_dofadr[model.joint(j).id] for j in joints], dtype=np.int64)


def qpos_indices(model: mujoco.MjModel, joints: tuple[str, ...]) -> np.ndarray:
    return np.array([model.jnt_qposadr[model.joint(j).id] for j in joints], dtype=np.int64)


def design_balance_lqr(model: mujoco.MjModel, data: mujoco.MjData,
                       gains: BalanceGains) -> np.ndarray:
    """Discrete LQR gain ``K`` (2, 8) with ``u = -K (s - s_ref)`` for the ball drives.

    Linearises the full model at ``data``'s state (upright, arm at its nominal pose) and keeps
    the rows and columns of the balance state; the arm servos are stiff enough to be treated
    as rigid for balancing.
    """
    import scipy.linalg  # ~0.8 s to import; only needed when an env is built

    nv, nu = model.nv, model.nu
    a = np.zeros((2 * nv + model.na, 2 * nv + model.na))
    b = np.zeros((2 * nv + model.na, nu))
    mujoco.mjd_transitionFD(model, data, 1e-6, True, a, b, None, None)
    dofs = dof_indices(model, BASE_JOINTS)
    rows = np.concatenate([dofs, nv + dofs])
    drives = [model.actuator("drive_x").id, model.actuator("drive_y").id]
    a_r = a[np.ix_(rows, rows)]
    b_r = b[np.ix_(rows, drives)]
    q = np.diag([gains.q_pos] * 2 + [gains.q_tilt] * 2 + [gains.q_vel] * 2
                + [gains.q_tilt_rate] * 2)
    r = np.eye(2) * gains.r_torque
    p = scipy.linalg.solve_discrete_are(a_r, b_r, q, r)
    k = np.linalg.solve(r + b_r.T @ p @ b_r, b_r.T @ p @ a_r)
    closed = np.abs(np.linalg.eigvals(a_r - b_r @ k))
    if closed.max() >= 1.0:
        raise RuntimeError(f"balance LQR is not stabilising (max |eig| {closed.max():.4f})")
    return k


@dataclass
class BalanceController:
    """LQR balancing + base velocity tracking; call :meth:`control` every physics step."""

    model: mujoco.MjModel
    gain: np.ndarray
    """(2, 8) LQR gain from :func:`design_balance_lqr`."""
    gains: BalanceGains
    ref_pos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """(2,) reference base position (m), integrated from the velocity command."""
    ref_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """(2,) reference base velocity (m/s), slewed towards the command."""
    cmd_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """(2,) commanded base velocity (m/s)."""

    def __post_init__(self) -> None:
        self._qpos = qpos_indices(self.model, BASE_JOINTS)
        self._dofs = dof_indices(self.model, BASE_JOINTS)
        self._drives = np.array([self.model.actuator("drive_x").id,
                                 self.model.actuator("drive_y").id])
        self._torso = self.model.body("torso").id
        self._ball = self.model.body("ball").id

    def reset(self, data: mujoco.MjData) -> None:
        self.ref_pos = data.qpos[self._qpos[:2]].copy()
        self.ref_vel = np.zeros(2)
        self.cmd_vel = np.zeros(2)

    def com_lean(self, data: mujoco.MjData) -> np.ndarray:
        """(2,) roll and pitch at which the body would be if its centre of mass were where it
        is now; zero when the COM is above the ball. Balancing this instead of the torso angle
        keeps the base from creeping when the arm moves the COM forward."""
        d = data.subtree_com[self._torso] - data.xpos[self._ball]  # (3,) world
        return np.array([np.arctan2(-d[1], d[2]), np.arctan2(d[0], d[2])])

    def control(self, data: mujoco.MjData, dt: float) -> None:
        step = self.gains.max_accel * dt
        self.ref_vel = self.ref_vel + np.clip(self.cmd_vel - self.ref_vel, -step, step)
        self.ref_pos = self.ref_pos + self.ref_vel * dt
        q = data.qpos[self._qpos]
        v = data.qvel[self._dofs]
        # Anti-windup: the reference never runs more than max_pos_error ahead of the robot,
        # so a base that lags (it must lean before it can accelerate) does not overshoot later.
        lim = self.gains.max_pos_error
        self.ref_pos = q[:2] + np.clip(self.ref_pos - q[:2], -lim, lim)
        err = np.concatenate([q, v])
        err[:2] = q[:2] - self.ref_pos
        err[2:4] = self.com_lean(data)
        err[4:6] = v[:2] - self.ref_vel
        data.ctrl[self._drives] = -self.gain @ err


@dataclass
class ArmTaskSpaceController:
    """End-effector position control relative to the ball centre, in world-aligned axes."""

    model: mujoco.MjModel
    cfg: BallbotConfig
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) end-effector target relative to the ball centre (m)."""
    grip: float = 0.0
    """Gripper command in [0, 1]: 0 = open, 1 = closed."""

    def __post_init__(self) -> None:
        self._torso = self.model.body("torso").id
        self._ball = self.model.body("ball").id
        self._arm_act = np.array([self.model.actuator(j).id for j in ARM_JOINTS])
        self._arm_q = qpos_indices(self.model, ARM_JOINTS)
        self._arm_v = dof_indices(self.model, ARM_JOINTS)
        self._q_des: np.ndarray | None = None
        self._finger_act = np.array([self.model.actuator(j).id for j in FINGER_JOINTS])
        # torso-frame offset from the ball centre to the ee at zero arm extension
        self._mount = np.array([self.cfg.torso_radius + self.cfg.ee_offset, 0.0,
                                self.cfg.shoulder_height])
        self._lo = np.array([self.model.jnt_range[self.model.joint(j).id, 0]
                             for j in ARM_JOINTS])
        self._hi = np.array([self.model.jnt_range[self.model.joint(j).id, 1]
                             for j in ARM_JOINTS])

    def reachable_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lower and upper ee offsets reachable with the torso upright."""
        return self._lo + self._mount, self._hi + self._mount

    def joint_targets(self, data: mujoco.MjData) -> np.ndarray:
        """(3,) arm slide positions that put the ee at :attr:`target` given the torso's lean."""
        rot = data.xmat[self._torso].reshape(3, 3)  # torso -> world
        return np.clip(rot.T @ self.target - self._mount, self._lo, self._hi)

    def reset(self, data: mujoco.MjData) -> None:
        """Forget the previous joint target (its finite difference is the feed-forward)."""
        self._q_des = None

    def control(self, data: mujoco.MjData, dt: float) -> None:
        q_des = self.joint_targets(data)
        # Velocity feed-forward from the moving target: without it the ee lags a retreating
        # target by v * kv / kp, i.e. it keeps pushing a block after the robot reacted.
        qd_des = np.zeros(3) if self._q_des is None else (q_des - self._q_des) / dt
        self._q_des = q_des
        q = data.qpos[self._arm_q]
        qd = data.qvel[self._arm_v]
        data.ctrl[self._arm_act] = (self.cfg.arm_kp * (q_des - q)
                                    + self.cfg.arm_kv * (np.clip(qd_des, -2.0, 2.0) - qd))
        data.ctrl[self._finger_act] = (1.0 - self.grip) * self.cfg.gripper_open
