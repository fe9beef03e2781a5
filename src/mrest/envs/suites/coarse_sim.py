"""The MuJoCo side of MT-Coarse: scene, Panda, controller, sensors and cameras."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from mrest.envs.render import MultiCameraRenderer
from mrest.envs.robot.osc import OperationalSpaceController
from mrest.envs.robot.panda import (
    ARM_VISUAL_GROUP,
    FINGER_MAX,
    Q_HOME,
    TCP_DOWN,
    PandaHandles,
    WristWrench,
)
from mrest.envs.scene import WRIST_ONLY_GROUP, TableTopScene
from mrest.envs.suites.franka_table import PROPRIO_DIM

if TYPE_CHECKING:
    from mrest.envs.suites.coarse_config import CoarseConfig
    from mrest.envs.suites.coarse_tasks import CoarseEpisode



# The wrist camera never sees the arm's links; only it can see the floor (see scene.py).
_CAMERA_GROUPS = {"skip_groups": {"wrist": (ARM_VISUAL_GROUP,)},
                  "show_groups": {"wrist": (WRIST_ONLY_GROUP,)}}


class CoarseSim:
    """One compiled scene plus the robot's low-level control loop and sensor readers."""

    def __init__(self, cfg: CoarseConfig):
        self.cfg = cfg
        # Both cameras of an instant are rendered side by side into one buffer.
        max_image = (max(cfg.third_person_size[1] + cfg.wrist_size[1], cfg.render_size),
                     max(cfg.third_person_size[0], cfg.wrist_size[0], cfg.render_size))
        self.scene = TableTopScene(n_slots=1 + cfg.n_distractors[1], wrist_fovy=cfg.wrist_fovy,
                                   max_image=max_image, physics_hz=cfg.physics_hz,
                                   robot_visual=cfg.robot_visual, low_poly=cfg.low_poly)
        self.model, self.data = self.scene.model, self.scene.data
        self.h = PandaHandles.from_model(self.model)
        self.osc = OperationalSpaceController(self.model, self.h, cfg.osc)
        self.target = np.zeros(3)
        self.finger_target = FINGER_MAX
        self._lo = np.asarray(cfg.workspace_low, float)
        self._hi = np.asarray(cfg.workspace_high, float)
        self._renderer: MultiCameraRenderer | None = None
        self._epoch = 0  # bumps whenever the state the derived quantities describe changes
        self._frames: tuple[int, list[np.ndarray]] = (-1, [])
        self._touch: tuple[int, tuple[bool, bool]] = (-1, (False, False))
        # Views made once (each costs ~0.5 us, in a loop that runs 750 times per simulated
        # second). The finger servos' actuator lengths are the finger joint positions, computed
        # by mj_step1 and left alone by mj_step2: they describe the start of the step, like the
        # kinematics the sensors read, with no per-step copy.
        d = self.data
        self._ctrl_arm = _view(d.ctrl, self.h.arm_act)
        self._ctrl_finger = _view(d.ctrl, self.h.finger_act)
        self._finger_len = _view(d.actuator_length, self.h.finger_act)
        self._tcp_pos = d.site_xpos[self.h.tcp_site]
        blank_tp = np.zeros((*cfg.third_person_size, 3), np.uint8)
        blank_wr = np.zeros((*cfg.wrist_size, 3), np.uint8)
        self._readers = {
            "third_person_rgb": (lambda: blank_tp) if cfg.blank_cameras else (
                lambda: self._camera_frames()[0]),
            "wrist_rgb": (lambda: blank_wr) if cfg.blank_cameras else (
                lambda: self._camera_frames()[1]),
            "force_torque": WristWrench(self.model, self.data, self.h),
            "proprio": self._proprio,
        }

    # ------------------------------------------------------------------ episode / control

    def start_episode(self, episode: CoarseEpisode) -> None:
        m, d, h = self.model, self.data, self.h
        self.scene.configure(list(episode.placements), dict(episode.receptacles))
        self._epoch += 1
        d.qpos[h.arm_qpos] = Q_HOME
        d.qpos[h.finger_qpos] = FINGER_MAX
        mujoco.mj_forward(m, d)
        self.target = d.site_xpos[h.tcp_site].copy()
        self.finger_target = FINGER_MAX
        self._ctrl_finger[:] = FINGER_MAX

    def set_action(self, action: np.ndarray) -> None:
        """Apply the speed, lead and workspace limits, then hold the command (one place)."""
        tcp = self._tcp_pos
        lead = self.cfg.max_lead
        # np.clip's Python wrapper costs ~2 us a call; the ufuncs do the same clipping.
        target = np.add(self.target, action[:3])
        np.minimum(target, tcp + lead, out=target)
        np.maximum(target, tcp - lead, out=target)
        np.minimum(target, self._hi, out=target)
        self.target = np.maximum(target, self._lo, out=target)
        grip = min(max(float(action[3]), -1.0), 1.0)
        self.finger_target = FINGER_MAX * (1.0 - grip) / 2.0
        # MuJoCo never writes ctrl, so the finger servos hold this until the next action.
        self._ctrl_finger[:] = self.finger_target

    def physics_step(self, fresh: bool) -> None:
        m, d = self.model, self.data
        if not fresh:
            mujoco.mj_step1(m, d)
        self.osc.torques(d, self.target, TCP_DOWN, self._ctrl_arm)
        mujoco.mj_step2(m, d)
        self._epoch += 1

    def refresh(self) -> None:
        mujoco.mj_forward(self.model, self.data)
        self._epoch += 1

    # ------------------------------------------------------------------ sensors

    def read(self, stream: str) -> np.ndarray:
        return self._readers[stream]()

    def _proprio(self) -> np.ndarray:
        out = np.empty(PROPRIO_DIM, np.float32)
        out[:3] = self._tcp_pos
        out[3] = self._finger_len[0] + self._finger_len[1]
        # The controller's own setpoint, as the hand's lead over the measured TCP: what the
        # robot was last told (a Franka reports it as O_T_EE_c). Actions move the setpoint, not
        # the hand, and the soft controller lets the hand trail it by centimetres; without
        # this a policy cannot tell "the setpoint is already there, wait" from "move on".
        np.subtract(self.target, self._tcp_pos, out=out[4:7], casting="unsafe")
        return out

    def target_touching_pads(self) -> tuple[bool, bool]:
        """Whether the target object touches the (left, right) finger pad (cached per state:
        the success test and the expert both ask every tick)."""
        if self._touch[0] != self._epoch:
            self._touch = (self._epoch, self.scene.touching_pads(0))
        return self._touch[1]

    def _camera_frames(self) -> list[np.ndarray]:
        """Both camera images of the current instant (rendered together once, then cached)."""
        if self._frames[0] != self._epoch:
            if self._renderer is None:
                self._renderer = MultiCameraRenderer(self.model)
            views = [("third_person", *self.cfg.third_person_size),
                     ("wrist", *self.cfg.wrist_size)]
            self._frames = (self._epoch, self._renderer.render_many(
                self.data, views, **_CAMERA_GROUPS))
        return self._frames[1]

    def render_camera(self, camera: str, height: int, width: int) -> np.ndarray:
        if self._renderer is None:
            self._renderer = MultiCameraRenderer(self.model)
        return self._renderer.render_many(self.data, [(camera, height, width)],
                                          **_CAMERA_GROUPS)[0]

    def privileged_state(self, episode: CoarseEpisode | None) -> dict[str, Any]:
        d, h = self.data, self.h
        pos, rot = self.scene.slot_pose(0)
        out: dict[str, Any] = {
            "tcp": d.site_xpos[h.tcp_site].copy(),
            "tcp_target": self.target.copy(),
            "gripper_width": float(self._finger_len[0] + self._finger_len[1]),
            "object_pos": pos,
            "object_rot": rot,
            "touching": self.target_touching_pads(),
        }
        if episode is not None:
            fp = episode.target.footprint
            out.update(
                task=episode.task, goal=episode.goal, object=episode.target, footprint=fp,
                grasp_point=pos + rot @ np.array([fp.grasp_x, 0.0, fp.grasp_z]),
                goal_pos=(None if episode.goal is None
                          else np.array(episode.receptacles[episode.goal])),
                start_pos=np.array(episode.placements[0].pose[:2]),
            )
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _view(arr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """A view of ``arr[idx]`` (writes go through); ``idx`` must be a contiguous ascending range."""
    idx = np.asarray(idx)
    if not (len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx)))):
        raise ValueError(f"indices {idx.tolist()} are not a contiguous range")
    return arr[int(idx[0]):int(idx[0]) + len(idx)]
