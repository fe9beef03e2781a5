"""Operational-space (Cartesian impedance) control of the Panda, run every physics step.

``tau = J^T Lambda [kp (x_d - x) - kd v; kp_rot e_R - kd_rot w] + N^T tau_posture + bias``
where ``Lambda = (J M^-1 J^T)^-1`` is the task-space inertia, ``bias`` the gravity and Coriolis
torques (``qfrc_bias``) and ``N`` the dynamically consistent null space that holds the elbow near
the home posture. Gains are mass-normalised (1/s^2): ``kp_pos = 350`` is soft, like the real arm
of the paper, so contacts stay gentle and the wrist force-torque signal is informative. The
caller bounds the position error (the suites keep the target within ``max_lead`` of the TCP), and
MuJoCo clamps the torques to the motors' limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrest.envs.robot.panda import Q_HOME, PandaHandles


@dataclass(frozen=True)
class OSCConfig:
    """Gains of the operational-space controller (mass-normalised, 1/s^2 and 1/s)."""

    kp_pos: float = 350.0
    """Translational stiffness."""
    kp_rot: float = 300.0
    """Rotational stiffness."""
    damping_ratio: float = 1.0
    """Critical damping by default: kd = 2 * ratio * sqrt(kp)."""
    kp_null: float = 20.0
    """Joint-space stiffness pulling the redundant degree of freedom to ``Q_HOME``."""


class OperationalSpaceController:
    """Computes arm joint torques that pull the tool centre point to a target pose.

    Written for speed (it runs ~750 times per simulated second): MuJoCo's sparse ``mj_solveM``
    and ``mj_mulM`` replace dense inverses of the full mass matrix, and buffers are reused.
    """

    def __init__(self, model, handles: PandaHandles, cfg: OSCConfig = OSCConfig()):
        self.model, self.h, self.cfg = model, handles, cfg
        if not (np.array_equal(handles.arm_dof, np.arange(7))
                and np.array_equal(handles.arm_qpos, np.arange(7))):
            raise ValueError("the Panda must be the first tree of the model (arm dofs 0..6)")
        nv = model.nv
        self._jac = np.zeros((6, nv))
        self._minv_jt = np.zeros((6, nv))
        self._vec = np.zeros(nv)
        self._mvec = np.zeros(nv)
        self._kd_pos = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_pos)
        self._kd_rot = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_rot)
        self._kd_null = 2 * np.sqrt(cfg.kp_null)
        self._eye6 = 1e-6 * np.eye(6)  # keeps the Cholesky factor defined near singularities
        self._lam_inv = np.zeros((6, 6))
        self._y = np.zeros(6)
        self._acc = np.zeros(6)
        self._err = np.zeros(6)
        self._kp6 = np.array([cfg.kp_pos] * 3 + [cfg.kp_rot] * 3)
        self._kd6 = np.array([self._kd_pos] * 3 + [self._kd_rot] * 3)
        self._quat = np.zeros(4)
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._rotvec = np.zeros(3)
        self._last_rot: np.ndarray | None = None

    def torques(self, data, target_pos: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
        """(7,) joint torques for TCP target position (3,) and rotation matrix (3, 3).

        Needs kinematics, the mass matrix and ``qfrc_bias`` of ``data`` to be current (after
        ``mj_step1`` or ``mj_forward``). The result is not clipped: MuJoCo clamps it to the
        motors' ``ctrlrange`` (the torque limits). Every numpy call costs microseconds here, so
        the math below is arranged into as few array operations as possible.
        """
        import mujoco

        m, h = self.model, self.h
        jac, err, acc = self._jac, self._err, self._acc
        mujoco.mj_jacSite(m, data, jac[:3], jac[3:], h.tcp_site)
        mujoco.mj_solveM(m, data, self._minv_jt, jac)  # rows: (M^-1 J^T)^T, (6, nv)
        J = jac[:, :7]  # (6, 7); the arm's dofs come first
        minv_jt = self._minv_jt[:, :7]  # (6, 7) = (M^-1 J^T)^T
        qvel = data.qvel[:7]

        # err = [x_d - x; rotation vector current -> target (world frame)]   (6,)
        xmat = data.site_xmat[h.tcp_site]
        mujoco.mju_mat2Quat(self._quat, xmat)
        if target_rot is not self._last_rot:
            mujoco.mju_mat2Quat(self._target_quat, np.ascontiguousarray(target_rot).ravel())
            self._last_rot = target_rot
        mujoco.mju_subQuat(self._rotvec, self._target_quat, self._quat)  # in the TCP frame
        np.dot(xmat.reshape(3, 3), self._rotvec, out=err[3:])
        np.subtract(target_pos, data.site_xpos[h.tcp_site], out=err[:3])
        # acc = Kp err - Kd J qdot                                              (6,)
        np.multiply(self._kp6, err, out=acc)
        acc -= self._kd6 * np.dot(J, qvel)

        # Null-space posture torque tau_p = M (kp_null (q0 - q) - kd_null qdot), then one
        # solve with the task-space inertia Lambda = (J M^-1 J^T)^-1:
        #   tau = J^T Lambda (acc - J M^-1 tau_p) + tau_p + bias
        vec = self._vec[:7]
        np.subtract(Q_HOME, data.qpos[:7], out=vec)
        vec *= self.cfg.kp_null
        vec -= self._kd_null * qvel
        mujoco.mj_mulM(m, data, self._mvec, self._vec)
        tau_p = self._mvec[:7]
        lam_inv = self._lam_inv
        np.dot(J, minv_jt.T, out=lam_inv)
        lam_inv += self._eye6
        mujoco.mju_cholFactor(lam_inv, 0.0)
        acc -= np.dot(minv_jt, tau_p)
        mujoco.mju_cholSolve(self._y, lam_inv, acc)
        tau = np.dot(self._y, J)
        tau += tau_p
        tau += data.qfrc_bias[:7]
        return tau
