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

import mujoco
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

    Written for speed: it runs every physics step (750 times per simulated second), where each
    Python-level call costs ~0.3-1 us. So every array is preallocated, views of the ``MjData``
    arrays are made once, every product writes into its buffer, the gain and null-space terms
    are one (6, 18) product, and MuJoCo's sparse ``mj_solveM`` / ``mj_mulM`` replace dense
    inverses of the full mass matrix: 21 calls, ~13 us (the previous arrangement: ~24 us).
    """

    def __init__(self, model, handles: PandaHandles, cfg: OSCConfig = OSCConfig()):
        self.model, self.h, self.cfg = model, handles, cfg
        if not (np.array_equal(handles.arm_dof, np.arange(7))
                and np.array_equal(handles.arm_qpos, np.arange(7))):
            raise ValueError("the Panda must be the first tree of the model (arm dofs 0..6)")
        nv = model.nv
        # Full-width (6, nv) rows: contiguous, so products need no copies, and exact, since the
        # TCP Jacobian is zero outside the arm's dofs 0..6.
        self._jac = np.zeros((6, nv))  # [J_pos; J_rot]
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]
        self._minv_jt = np.zeros((6, nv))  # rows: (M^-1 J^T)^T
        self._minv_jt_t = self._minv_jt.T
        self._vec = np.zeros(nv)  # posture acceleration, arm dofs only (the rest stays 0)
        self._vec7 = self._vec[:7]
        self._tmp7 = np.zeros(7)
        self._mvec = np.zeros(nv)  # M @ vec; its arm part is the posture torque tau_p
        self._mvec7, self._mvec_rest = self._mvec[:7], self._mvec[7:]
        self._jty = np.zeros(nv)
        self._jty7 = self._jty[:7]
        kd_pos = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_pos)
        kd_rot = 2 * cfg.damping_ratio * np.sqrt(cfg.kp_rot)
        self._kp_null, self._kd_null = cfg.kp_null, 2 * np.sqrt(cfg.kp_null)
        self._eye6 = 1e-6 * np.eye(6)  # keeps the Cholesky factor defined near singularities
        self._lam_inv = np.zeros((6, 6))
        self._y = np.zeros(6)
        self._acc = np.zeros(6)
        # s = [err (6); J qdot (6); J M^-1 tau_p (6)] and acc = gains @ s, i.e.
        # acc = Kp err - Kd J qdot - J M^-1 tau_p in one product.
        self._s = np.zeros(18)
        self._err_pos, self._err_rot = self._s[:3], self._s[3:6]
        self._jqd, self._jminv_tp = self._s[6:12], self._s[12:]
        self._gains = np.hstack([np.diag([cfg.kp_pos] * 3 + [cfg.kp_rot] * 3),
                                 -np.diag([kd_pos] * 3 + [kd_rot] * 3), -np.eye(6)])
        self._quat = np.zeros(4)
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._rotvec = np.zeros(3)
        self._tau = np.zeros(7)
        self._last_rot: np.ndarray | None = None
        self._data = None

    def _bind(self, data) -> None:
        """Views of the ``data`` arrays read every step (making a view costs ~0.5 us)."""
        s = self.h.tcp_site
        self._data = data
        self._qpos7, self._qvel, self._qvel7 = data.qpos[:7], data.qvel, data.qvel[:7]
        self._xpos, self._xmat = data.site_xpos[s], data.site_xmat[s]
        self._xmat33 = self._xmat.reshape(3, 3)
        self._bias7 = data.qfrc_bias[:7]

    def torques(self, data, target_pos: np.ndarray, target_rot: np.ndarray,
                out: np.ndarray | None = None) -> np.ndarray:
        """(7,) joint torques for TCP target position (3,) and rotation matrix (3, 3).

        Needs kinematics, the mass matrix and ``qfrc_bias`` of ``data`` to be current (after
        ``mj_step1`` or ``mj_forward``). Writes into ``out`` (e.g. a view of ``data.ctrl``) when
        given, else into an internal buffer that the next call overwrites. The result is not
        clipped: MuJoCo clamps it to the motors' ``ctrlrange`` (the torque limits).
        """
        if data is not self._data:
            self._bind(data)
        m = self.model
        jac, minv_jt, lam_inv = self._jac, self._minv_jt, self._lam_inv
        mujoco.mj_jacSite(m, data, self._jacp, self._jacr, self.h.tcp_site)
        mujoco.mj_solveM(m, data, minv_jt, jac)
        # Lambda^-1 = J M^-1 J^T (6, 6), factorised once, solved once below.
        jac.dot(self._minv_jt_t, lam_inv)
        lam_inv += self._eye6
        mujoco.mju_cholFactor(lam_inv, 0.0)

        # err = [x_d - x; rotation vector current -> target (world frame)]   (6,)
        np.subtract(target_pos, self._xpos, self._err_pos)
        mujoco.mju_mat2Quat(self._quat, self._xmat)
        if target_rot is not self._last_rot:
            mujoco.mju_mat2Quat(self._target_quat, np.ascontiguousarray(target_rot).ravel())
            self._last_rot = target_rot
        mujoco.mju_subQuat(self._rotvec, self._target_quat, self._quat)  # in the TCP frame
        self._xmat33.dot(self._rotvec, self._err_rot)
        jac.dot(self._qvel, self._jqd)

        # Null-space posture torque tau_p = M (kp_null (q0 - q) - kd_null qdot), then one
        # solve with the task-space inertia Lambda = (J M^-1 J^T)^-1:
        #   tau = J^T Lambda (Kp err - Kd J qdot - J M^-1 tau_p) + tau_p + bias
        vec7, tmp7 = self._vec7, self._tmp7
        np.subtract(Q_HOME, self._qpos7, vec7)
        vec7 *= self._kp_null
        np.multiply(self._qvel7, self._kd_null, tmp7)
        vec7 -= tmp7
        mujoco.mj_mulM(m, data, self._mvec, self._vec)
        self._mvec_rest.fill(0.0)  # tau_p drives the arm's joints only, not the fingers
        minv_jt.dot(self._mvec, self._jminv_tp)
        self._gains.dot(self._s, self._acc)  # Kp err - Kd J qdot - J M^-1 tau_p
        mujoco.mju_cholSolve(self._y, lam_inv, self._acc)
        self._y.dot(jac, self._jty)
        tau = self._tau if out is None else out
        np.add(self._jty7, self._mvec7, tau)
        tau += self._bias7
        return tau
