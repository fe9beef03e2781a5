"""The dynamic pick-up scene and its physics loop, in plain MuJoCo (no Gymnasium).

A table with two tall, light blocks; the ballbot starts out of reach and must roll up and pick
the named block. The blocks topple when pushed for more than a few millimetres, so contact has
to be caught within milliseconds. :class:`BallbotPickSim` owns the model, the always-on
balance and task-space controllers and the privileged state; the Gymnasium suite
(``mrest.envs.suites.dynamic``) samples its sensors at their native rates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mrest.envs.robot.ballbot import ROBOT_MATERIALS, BallbotConfig, robot_xml
from mrest.envs.robot.ballbot_control import (
    ARM_JOINTS,
    BASE_JOINTS,
    FINGER_JOINTS,
    ArmTaskSpaceController,
    BalanceController,
    BalanceGains,
    design_balance_lqr,
    dof_indices,
    qpos_indices,
)

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.1),
    "blue": (0.1, 0.25, 0.85),
    "green": (0.1, 0.7, 0.2),
    "yellow": (0.9, 0.8, 0.1),
    "purple": (0.55, 0.2, 0.7),
    "orange": (0.95, 0.5, 0.1),
}
"""Block colours by name; the train split uses red and blue, held-out ones the others."""


THIRD_PERSON_POS = (-0.45, -2.05, 1.45)
THIRD_PERSON_TARGET = (-0.5, 0.0, 0.55)
"""Suite version 1's static camera: across the robot's path at the table from the side, so
far that a 4 cm block is 2 pixels wide at 96 px (1 at the mini VLM's 64). The defaults of
:class:`DynamicTaskConfig`, so recordings made before the camera was a setting rebuild with
the view they were recorded with."""
TABLE_VIEW_POS = (0.75, -0.25, 0.95)
TABLE_VIEW_TARGET = (0.10, 0.0, 0.40)
"""The suite's camera since version 2 (``mrest.envs.suites.dynamic``): from beyond the table,
down across the block region towards the robot's approach, so a block is about 4 x 12 pixels
at 96 px (2.5 times version 1's width), the whole region is in view, and the robot stays in
view behind the blocks (nothing stands between the camera and them)."""


@dataclass(frozen=True)
class DynamicTaskConfig:
    """Scene, randomisation and timing of the dynamic pick-up task (SI units)."""

    physics_hz: float = 750.0
    """Physics (and balance / task-space controller) rate; 750 Hz puts the 75 Hz control,
    250 Hz force-torque / proprio and 30 Hz camera times exactly on the physics grid."""
    table_top: float = 0.40
    """Height of the table top."""
    table_depth: float = 0.35
    """Table extent in x, from its front edge at x = 0."""
    table_width: float = 1.0
    """Table extent in y, centred on y = 0."""
    block_half: tuple[float, float, float] = (0.02, 0.02, 0.06)
    """Half sizes of each block: tall and narrow, so it tips before it slides."""
    block_mass: float = 0.06
    """Mass of each block (light: a push topples it)."""
    block_friction: float = 1.0
    """Sliding friction of the blocks (high: the push tips rather than slides them)."""
    block_region: tuple[float, float, float, float] = (0.05, 0.25, -0.35, 0.35)
    """x_min, x_max, y_min, y_max of block centres: 20 cm deep, 70 cm wide."""
    min_block_gap: float = 0.18
    """Minimum y distance between the two blocks' centres, so the gripper fits between."""
    start_nominal: tuple[float, float] = (-1.05, 0.0)
    """Nominal start of the ball centre (out of reach of the table)."""
    start_range: tuple[float, float] = (0.5, 0.5)
    """Size of the start region around the nominal pose (x, y)."""
    episode_s: float = 5.0
    """Episode length in sim seconds."""
    lift_height: float = 0.05
    """Block bottom must be this far above the table to count as lifted."""
    upright_deg: float = 20.0
    """Block tilt from vertical must stay below this to count as upright."""
    hold_s: float = 0.4
    """Success requires the block lifted, upright and in the gripper for this long."""
    max_ee_speed: float = 0.8
    """Limit of each end-effector velocity command component (m/s)."""
    max_base_speed: float = 0.8
    """Limit of each base velocity command component (m/s)."""
    image_size: tuple[int, int] = (96, 96)
    """(H, W) of the rendered camera images."""
    third_person_pos: tuple[float, float, float] = THIRD_PERSON_POS
    """World position of the static third-person camera (its field of view is 55 degrees)."""
    third_person_target: tuple[float, float, float] = THIRD_PERSON_TARGET
    """The point it looks at."""
    ball: BallbotConfig = field(default_factory=BallbotConfig)
    """Robot dimensions and limits."""
    balance: BalanceGains = field(default_factory=BalanceGains)
    """Balance controller weights."""




def look_at_xyaxes(pos: tuple[float, ...], target: tuple[float, ...]) -> tuple[float, ...]:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with world z up."""
    fwd = np.asarray(target, dtype=float) - np.asarray(pos, dtype=float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return (*right, *up)


def _vec(v: tuple[float, ...]) -> str:
    return " ".join(f"{x:.5f}" for x in v)


def scene_xml(cfg: DynamicTaskConfig) -> str:
    """The full MJCF of the scene: floor, table, two blocks, the ballbot, two cameras."""
    robot = robot_xml(cfg.ball, cfg.start_nominal)
    hx, hy, hz = cfg.block_half
    tt, td, tw = cfg.table_top, cfg.table_depth, cfg.table_width
    blocks = "".join(
        f"""
    <body name="block{i}" pos="{0.15} {0.2 * (2 * i - 1)} {tt + hz}">
      <freejoint name="block{i}"/>
      <geom name="block{i}" type="box" size="{hx} {hy} {hz}" mass="{cfg.block_mass}"
            rgba="1 1 1 1" friction="{cfg.block_friction} 0.005 0.0001" condim="4"
            solref="0.005 1"
            contype="1" conaffinity="1"/>
    </body>"""
        for i in range(2)
    )
    legs = "".join(
        f"""<geom type="box" pos="{x} {y} {tt / 2}" size="0.02 0.02 {tt / 2}" material="legs"
              contype="0" conaffinity="0"/>"""
        for x in (0.03, td - 0.03)
        for y in (-tw / 2 + 0.03, tw / 2 - 0.03)
    )
    cam_axes = _vec(look_at_xyaxes(cfg.third_person_pos, cfg.third_person_target))
    return f"""
<mujoco model="mrest_dynamic">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{1.0 / cfg.physics_hz!r}" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <quality offsamples="0" shadowsize="0"/>
    <global offwidth="{max(cfg.image_size[1], 64)}" offheight="{max(cfg.image_size[0], 64)}"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.55 0.55"
             rgb2="0.45 0.45 0.45" width="64" height="64"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="table" rgba="0.62 0.45 0.3 1"/>
    <material name="legs" rgba="0.35 0.25 0.18 1"/>{ROBOT_MATERIALS}
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="floor" contype="1"
          conaffinity="1"/>
    <body name="table" pos="0 0 0">
      <geom name="table_top" type="box" pos="{td / 2} 0 {tt - 0.02}"
            size="{td / 2} {tw / 2} 0.02" material="table" contype="1" conaffinity="3"/>
      {legs}
    </body>
    <camera name="third_person" pos="{_vec(cfg.third_person_pos)}"
            xyaxes="{cam_axes}" fovy="55"/>{blocks}{robot["body"]}
  </worldbody>
  <tendon>{robot["tendon"]}
  </tendon>
  <actuator>{robot["actuator"]}
  </actuator>
  <sensor>{robot["sensor"]}
  </sensor>
</mujoco>"""


@dataclass(frozen=True)
class EpisodeLayout:
    """What one reset draws: robot start, block positions and colours, the target block."""

    start_xy: tuple[float, float]
    block_xy: tuple[tuple[float, float], tuple[float, float]]
    colours: tuple[str, str]
    target: int
    """Index (0 or 1) of the block named by the instruction."""

    @property
    def instruction(self) -> str:
        return f"pick up the {self.colours[self.target]} block"


def draw_layout(cfg: DynamicTaskConfig, rng: np.random.Generator,
                colours: tuple[str, ...] = ("red", "blue")) -> EpisodeLayout:
    """Draw a start pose, two non-overlapping block positions and the target block."""
    x0, x1, y0, y1 = cfg.block_region
    while True:
        ys = rng.uniform(y0, y1, size=2)
        if abs(ys[0] - ys[1]) >= cfg.min_block_gap:
            break
    xs = rng.uniform(x0, x1, size=2)
    pair = rng.choice(len(colours), size=2, replace=False)
    sx = cfg.start_nominal[0] + rng.uniform(-0.5, 0.5) * cfg.start_range[0]
    sy = cfg.start_nominal[1] + rng.uniform(-0.5, 0.5) * cfg.start_range[1]
    return EpisodeLayout(
        start_xy=(float(sx), float(sy)),
        block_xy=((float(xs[0]), float(ys[0])), (float(xs[1]), float(ys[1]))),
        colours=(colours[pair[0]], colours[pair[1]]),
        target=int(rng.integers(2)),
    )


class BallbotPickSim:
    """Model, controllers and state of the dynamic pick-up task; one instance per env."""

    def __init__(self, cfg: DynamicTaskConfig | None = None):
        self.cfg = cfg or DynamicTaskConfig()
        self.model = mujoco.MjModel.from_xml_string(scene_xml(self.cfg))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._base_q = qpos_indices(m, BASE_JOINTS)
        self._base_v = dof_indices(m, BASE_JOINTS)
        self._arm_q = qpos_indices(m, ARM_JOINTS)
        self._finger_q = qpos_indices(m, FINGER_JOINTS)
        self._block_q = [m.jnt_qposadr[m.joint(f"block{i}").id] for i in range(2)]
        self._block_body = [m.body(f"block{i}").id for i in range(2)]
        self._block_geom = [m.geom(f"block{i}").id for i in range(2)]
        self._ee = m.site("ee").id
        self._hand_geoms = {m.geom(n).id for n in ("palm", "finger_l", "finger_r")}
        self._ball = m.body("ball").id
        self._ft = [m.sensor("ft_force").adr[0], m.sensor("ft_torque").adr[0]]
        self.arm = ArmTaskSpaceController(m, self.cfg.ball)
        self.home_offset = np.array([0.35, 0.0, 0.45])
        """(3,) ee target relative to the ball centre at reset: arm tucked, above table."""
        self._put_home(self.cfg.start_nominal)  # linearise away from the table
        gain = design_balance_lqr(m, self.data, self.cfg.balance)
        self.balance = BalanceController(m, gain, self.cfg.balance)
        self.layout: EpisodeLayout | None = None
        self.ee_target = self.ball_pos() + self.home_offset
        """(3,) world-frame end-effector target."""
        self.ee_vel_cmd = np.zeros(3)

    # -- reset -------------------------------------------------------------------------------

    def _put_home(self, start_xy: tuple[float, float]) -> None:
        """Upright, at rest, arm at the home pose, gripper open; recomputes derived state."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[self._base_q[:2]] = np.asarray(start_xy) - np.asarray(self.cfg.start_nominal)
        self.arm.target = self.home_offset.copy()
        self.arm.grip = 0.0
        mujoco.mj_forward(self.model, d)
        d.qpos[self._arm_q] = self.arm.joint_targets(d)
        self.arm.reset(d)
        d.qpos[self._finger_q] = self.cfg.ball.gripper_open
        self.forward()

    def reset(self, layout: EpisodeLayout) -> None:
        self.layout = layout
        self._put_home(layout.start_xy)
        d = self.data
        for i in range(2):
            adr = self._block_q[i]
            bx, by = layout.block_xy[i]
            d.qpos[adr:adr + 7] = [bx, by, self.cfg.table_top + self.cfg.block_half[2],
                                   1, 0, 0, 0]
            self.model.geom_rgba[self._block_geom[i], :3] = COLOURS[layout.colours[i]]
        self.forward()
        self.balance.reset(d)
        self.ee_target = self.ball_pos() + self.home_offset
        self.ee_vel_cmd = np.zeros(3)

    # -- stepping ----------------------------------------------------------------------------

    def command(self, ee_vel: np.ndarray, base_vel: np.ndarray, grip: float) -> None:
        """Task-space command, held until the next one: ee and base velocities, gripper.

        ``ee_vel`` (3,) moves the end-effector target in the world frame (m/s), so a target
        stays put while the base rolls; ``base_vel`` (2,) is the balance controller's velocity
        command (m/s); ``grip`` in [0, 1] closes the gripper.
        """
        self.ee_vel_cmd = np.clip(np.asarray(ee_vel, dtype=float), -self.cfg.max_ee_speed,
                                  self.cfg.max_ee_speed)
        self.balance.cmd_vel = np.clip(np.asarray(base_vel, dtype=float),
                                       -self.cfg.max_base_speed, self.cfg.max_base_speed)
        self.arm.grip = float(np.clip(grip, 0.0, 1.0))

    def forward(self) -> None:
        """Recompute derived quantities (kinematics, sensors) for the current state."""
        mujoco.mj_forward(self.model, self.data)
        self._snapshot()

    def _snapshot(self) -> None:
        # Readouts use the joint state at the start of the last step, like MuJoCo's derived
        # quantities (xpos, sensordata) do after mj_step: one consistent instant.
        self._qpos = self.data.qpos.copy()
        self._qvel = self.data.qvel.copy()

    def physics_step(self) -> None:
        """One physics step with the balance and task-space controllers in the loop.

        Afterwards every readout describes the state at the *start* of the step (the state the
        controllers acted on), as ``mrest.envs.base`` expects.
        """
        dt = self.model.opt.timestep
        mujoco.mj_step1(self.model, self.data)
        self._snapshot()
        ball = self.ball_pos()
        # The world-frame target moves with the command and is kept within the arm's reach
        # of the ball, so an unreachable command cannot wind up.
        lo, hi = self.arm.reachable_range()
        self.ee_target = ball + np.clip(self.ee_target + self.ee_vel_cmd * dt - ball, lo, hi)
        self.arm.target = self.ee_target - ball
        self.balance.control(self.data, dt)
        self.arm.control(self.data, dt)
        mujoco.mj_step2(self.model, self.data)

    # -- readouts ----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def ball_xy(self) -> np.ndarray:
        return self.data.xpos[self._ball, :2].copy()

    def ball_pos(self) -> np.ndarray:
        return self.data.xpos[self._ball].copy()

    def base_vel(self) -> np.ndarray:
        return self._qvel[self._base_v[:2]].copy()

    def tilt(self) -> np.ndarray:
        """(2,) torso roll and pitch (rad)."""
        return self._qpos[self._base_q[2:]].copy()

    def tilt_rate(self) -> np.ndarray:
        return self._qvel[self._base_v[2:]].copy()

    def ee_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._ee].copy()

    def ee_vel(self) -> np.ndarray:
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._ee,
                                 vel, 0)
        return vel[3:].copy()

    def gripper_width(self) -> float:
        return float(self._qpos[self._finger_q].sum())

    def force_torque(self) -> np.ndarray:
        """(6,) wrist wrench (force then torque) in the wrist frame, as the sensor reads it."""
        f, t = self._ft
        return np.concatenate([self.data.sensordata[f:f + 3], self.data.sensordata[t:t + 3]])

    def block_pos(self, i: int) -> np.ndarray:
        return self.data.xpos[self._block_body[i]].copy()

    def block_tilt_deg(self, i: int) -> float:
        """Angle between the block's long axis and the vertical."""
        z = self.data.xmat[self._block_body[i]].reshape(3, 3)[2, 2]
        return float(np.degrees(np.arccos(np.clip(z, -1.0, 1.0))))

    def block_lifted(self, i: int) -> bool:
        bottom = self.block_pos(i)[2] - self.cfg.block_half[2]
        return bool(bottom - self.cfg.table_top > self.cfg.lift_height)

    def block_in_gripper(self, i: int) -> bool:
        rel = self.block_pos(i) - self.ee_pos()
        return bool(np.linalg.norm(rel[:2]) < 0.05 and abs(rel[2]) < self.cfg.block_half[2])

    def hand_touches(self, i: int) -> bool:
        """Ground truth: the palm or a finger touches block ``i``."""
        blk = self._block_geom[i]
        for c in self.data.contact[: self.data.ncon]:
            pair = (int(c.geom1), int(c.geom2))
            if blk in pair and (pair[0] in self._hand_geoms or pair[1] in self._hand_geoms):
                return True
        return False

    def success_now(self) -> bool:
        """The target block is lifted, upright and between the fingers right now."""
        assert self.layout is not None
        i = self.layout.target
        return (self.block_lifted(i) and self.block_tilt_deg(i) < self.cfg.upright_deg
                and self.block_in_gripper(i))

    def fallen(self) -> bool:
        """The ballbot itself fell over (lean beyond 30 degrees)."""
        return bool(np.abs(self.tilt()).max() > np.radians(30))
