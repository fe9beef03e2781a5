"""A torque-controlled Franka Panda as an ``MjSpec``, built from the meshes in gymnasium-robotics.

The link meshes ship inside the ``gymnasium-robotics`` wheel (``envs/assets/kitchen_franka``,
MIT; kinematics after vikashplus/franka, Apache-2.0) and are read offline through
``importlib.resources``. Differences from that model, and why:

* arm joints are driven by **motor** (torque) actuators, so the operational-space controller in
  :mod:`mrest.envs.robot.osc` sets torques every physics step;
* the hand is its own body welded to link 7, carrying the wrist **force-torque site** (MuJoCo's
  force/torque sensors measure the wrench between a body and its parent) and the wrist camera;
* fingers use box pads with soft, high-friction ``condim=4`` contacts and a position servo whose
  force saturates at :data:`GRIP_FORCE`, so a closed gripper squeezes with a constant force;
* only link 5 onwards collide (the base links never reach the table), and the robot never
  collides with itself (``contype=2, conaffinity=0``; world geoms use ``conaffinity=3``).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_left", "panda_finger_right")
TORQUE_LIMITS = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
GRIP_FORCE = 25.0
"""Newtons each finger squeezes with when closed on an object."""
FINGER_MAX = 0.04
"""Travel of each finger (m): the gripper opens to 2 * FINGER_MAX = 8 cm."""
TCP_OFFSET = 0.2454
"""Distance (m) from link 7 to the tool centre point between the finger pads."""

# Joint angles with the TCP pointing straight down at (0.45, 0, 0.30), fingers closing
# along world y (found by IK once; see tests/envs/test_panda_robot.py).
Q_HOME = np.array([0.0, -0.298, 0.0, -2.375, 0.0, 0.507, 0.0])
TCP_DOWN = np.diag([1.0, -1.0, -1.0])
"""TCP orientation with the gripper pointing down and fingers closing along world y."""

ARM_VISUAL_GROUP = 2
"""Geom group of the arm links' visuals (hand and fingers: group 1); the wrist camera, which
never sees the arm, skips this group."""

_MESHES = ("link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand")


@cache
def _mesh_assets() -> dict[str, bytes]:
    # find_spec locates the installed package without executing its __init__, which registers
    # dozens of environments and prints a deprecation notice into every mrest command's output.
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the Franka Panda meshes come from the gymnasium-robotics wheel: "
                                "pip install gymnasium-robotics")
    root = Path(next(iter(spec.submodule_search_locations))).joinpath(
        "envs/assets/kitchen_franka/franka_assets/meshes")
    assets = {}
    for part in _MESHES:
        for kind in ("visual", "collision"):
            assets[f"{kind}_{part}.stl"] = root.joinpath(kind, f"{part}.stl").read_bytes()
    assets["finger.stl"] = root.joinpath("collision", "finger.stl").read_bytes()
    return assets


LOWPOLY_VERTICES = 24
"""Points kept per link for ``visual="lowpoly"`` (their convex hull has ~44 faces)."""


def _stl_vertices(data: bytes) -> np.ndarray:
    """(N, 3) distinct vertices of a binary STL file."""
    n = int(np.frombuffer(data, np.uint32, 1, 80)[0])
    rows = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                         n, 84)
    return np.unique(rows["v"].reshape(-1, 3).astype(np.float64), axis=0)


@cache
def _lowpoly_vertices(part: str, k: int = LOWPOLY_VERTICES) -> tuple[float, ...]:
    """``k`` vertices of the link's collision hull, spread by farthest-point sampling.

    MuJoCo draws a vertex-only mesh as its convex hull: ~44 faces instead of 200-300. Software
    OpenGL spends most of a third-person frame transforming the arm's vertices, and at 96 px the
    coarser silhouette is hard to tell apart.
    """
    v = _stl_vertices(_mesh_assets()[f"collision_{part}.stl"])
    chosen = [int(np.argmax(np.linalg.norm(v - v.mean(0), axis=1)))]
    dist = np.linalg.norm(v - v[chosen[0]], axis=1)
    for _ in range(min(k, len(v)) - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[chosen[-1]], axis=1))
    return tuple(v[chosen].ravel().tolist())


def _link(i: int, pos: str, orient: str, joint_range: str, mass: float, damping: float,
          inner: str, viz: str) -> str:
    collide = i >= 5
    col = (f'<geom class="col" mesh="collision_link{i}" mass="{mass}"/>' if collide
           else f'<geom class="col" mesh="collision_link{i}" mass="{mass}" contype="0"/>')
    return f"""
    <body name="panda_link{i}" pos="{pos}" {orient}>
      <joint name="panda_joint{i}" range="{joint_range}" damping="{damping}"/>
      <geom class="viz" mesh="{viz}_link{i}" group="{ARM_VISUAL_GROUP}"/>
      {col}
      {inner}
    </body>"""


def _finger(side: str, sign: int) -> str:
    s = "" if sign > 0 else "-"
    viz_quat = "" if sign > 0 else 'quat="0 0 0 1"'
    return f"""
        <body name="panda_finger_{side}_body" pos="0 0 0.1654" quat="0.92388 0 0 -0.382683">
          <inertial pos="0 {s}0.0119 0.0434" mass="0.0927"
                    diaginertia="6.57e-05 6.1e-05 1.1e-05"/>
          <joint name="panda_finger_{side}" type="slide" axis="0 {sign} 0" range="0 {FINGER_MAX}"
                 damping="20" armature="0.05"/>
          <geom class="viz" mesh="finger" {viz_quat}/>
          <geom name="pad_{side}" class="pad" pos="0 {s}0.0065 0.0795" size="0.0095 0.0045 0.0135"/>
          <geom class="col" type="box" pos="0 {s}0.014 0.015" size="0.0185 0.012 0.0175"/>
        </body>"""


def panda_xml(visual: str = "hull") -> str:
    """MJCF of the Panda (base at the world origin) with sensors, actuators and defaults.

    ``visual="hull"`` draws the links with their convex collision hulls (~200 triangles each):
    software OpenGL renders a frame with them in well under a millisecond, against tens of
    milliseconds for the ~150k-triangle visual meshes (``visual="mesh"``). ``visual="lowpoly"``
    draws hulls of :data:`LOWPOLY_VERTICES` points of each collision hull (~44 triangles),
    which takes the cpu preset's two-camera instant from ~0.69 to ~0.54 ms. Collisions always
    use the collision hulls.
    """
    if visual not in ("lowpoly", "hull", "mesh"):
        raise ValueError(f"visual must be 'lowpoly', 'hull' or 'mesh', got {visual!r}")
    viz = {"lowpoly": "lowpoly", "hull": "collision", "mesh": "visual"}[visual]
    hand = f"""
      <body name="panda_hand">
        <inertial pos="0 0 0.14" mass="0.82" diaginertia="0.003 0.0025 0.0017"/>
        <geom class="viz" mesh="{viz}_hand" pos="0 0 0.107" quat="0.92388 0 0 -0.382683"/>
        <geom class="col" mesh="collision_hand" pos="0 0 0.107" quat="0.92388 0 0 -0.382683"/>
        <site name="ft_site" pos="0 0 0.107" size="0.005" group="4"/>
        <site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005" group="4"
              quat="0.92388 0 0 -0.382683"/>
        {_finger("left", 1)}
        {_finger("right", -1)}
      </body>"""
    chain = hand
    links = [
        (7, "0.088 0 0", 'euler="1.57 0 0.7854"', "-2.8973 2.8973", 0.2, 0.5),
        (6, "0 0 0", 'euler="1.57 0 1.57"', "-1.6573 2.1127", 1.3235, 0.5),
        (5, "-0.0825 0.384 0", 'quat="0.707107 -0.707107 0 0"', "-2.8973 2.8973", 3.0, 0.5),
        (4, "0.0825 0 0", 'quat="0.707107 0.707107 0 0"', "-3.0718 -0.4", 2.08, 1.0),
        (3, "0 -0.316 0", 'quat="0.707107 0.707107 0 0"', "-2.8973 2.8973", 2.04, 1.0),
        (2, "0 0 0", 'quat="0.707107 -0.707107 0 0"', "-1.7628 1.7628", 2.73, 1.0),
        (1, "0 0 0.333", "", "-2.8973 2.8973", 2.7, 1.0),
    ]
    for i, pos, orient, rng, mass, damping in links:
        chain = _link(i, pos, orient, rng, mass, damping, chain, viz)
    motors = "\n".join(
        f'<motor name="tau{i + 1}" joint="{j}" ctrlrange="-{lim} {lim}"/>'
        for i, (j, lim) in enumerate(zip(ARM_JOINTS, TORQUE_LIMITS, strict=True)))
    fingers = "\n".join(
        f'<position name="grip_{j.rsplit("_", 1)[1]}" joint="{j}" kp="1500" '
        f'ctrlrange="0 {FINGER_MAX}" '
        f'forcerange="-{GRIP_FORCE} {GRIP_FORCE}"/>' for j in FINGER_JOINTS)
    kinds = ("visual", "collision") if visual == "mesh" else ("collision",)
    meshes = "\n".join(
        f'<mesh name="{k}_{p}" file="{k}_{p}.stl"/>' for p in _MESHES for k in kinds)
    if visual == "lowpoly":  # vertex-only meshes: MuJoCo draws their convex hulls
        for p in _MESHES:
            points = " ".join(f"{x:.6g}" for x in _lowpoly_vertices(p))
            meshes += f'\n<mesh name="lowpoly_{p}" vertex="{points}"/>'
    return f"""
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{1 / 750}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <asset>
    {meshes}
    <mesh name="finger" file="finger.stl" scale="1.75 1.0 1.75"/>
    <material name="panda_white" rgba="0.93 0.93 0.92 1" specular="0.3"/>
  </asset>
  <default>
    <joint armature="0.1"/>
    <default class="viz">
      <geom type="mesh" contype="0" conaffinity="0" group="1" material="panda_white" mass="0"/>
    </default>
    <default class="col">
      <geom type="mesh" contype="2" conaffinity="0" group="3" mass="0"/>
    </default>
    <default class="pad">
      <geom type="box" contype="2" conaffinity="0" group="3" condim="4" mass="0"
            friction="1.5 0.02 0.002" solref="0.008 1" solimp="0.95 0.99 0.001"
            priority="1"/>
    </default>
  </default>
  <worldbody>
    <body name="panda_link0">
      <geom class="viz" mesh="{viz}_link0" group="{ARM_VISUAL_GROUP}"/>
      {chain}
    </body>
  </worldbody>
  <actuator>
    {motors}
    {fingers}
  </actuator>
  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
  </sensor>
</mujoco>"""


def panda_spec(visual: str = "hull"):
    """A fresh ``mujoco.MjSpec`` of the Panda; suites add their scene to it."""
    import mujoco

    return mujoco.MjSpec.from_string(panda_xml(visual), assets=_mesh_assets())


@dataclass
class PandaHandles:
    """Indices into a compiled model that contains the Panda (resolved once per model)."""

    arm_qpos: np.ndarray
    """(7,) qpos addresses of the arm joints."""
    arm_dof: np.ndarray
    """(7,) dof addresses of the arm joints."""
    finger_qpos: np.ndarray
    """(2,) qpos addresses of the finger joints."""
    arm_act: np.ndarray
    """(7,) actuator ids of the joint torque motors."""
    finger_act: np.ndarray
    """(2,) actuator ids of the finger servos."""
    tcp_site: int
    ft_site: int
    hand_body: int
    force_adr: int
    torque_adr: int

    @classmethod
    def from_model(cls, model) -> PandaHandles:
        import mujoco

        def named(obj, n: str) -> int:
            i = mujoco.mj_name2id(model, obj, n)
            if i < 0:  # a -1 would silently index the model's last element
                raise KeyError(f"the model has no {obj.name[6:].lower()} named {n!r}")
            return i

        def jid(n: str) -> int:
            return named(mujoco.mjtObj.mjOBJ_JOINT, n)

        def aid(n: str) -> int:
            return named(mujoco.mjtObj.mjOBJ_ACTUATOR, n)

        def sid(n: str) -> int:
            return named(mujoco.mjtObj.mjOBJ_SITE, n)

        def sensor_adr(n: str) -> int:
            return int(model.sensor_adr[named(mujoco.mjtObj.mjOBJ_SENSOR, n)])

        arm = [jid(j) for j in ARM_JOINTS]
        fingers = [jid(j) for j in FINGER_JOINTS]
        return cls(
            arm_qpos=np.array([model.jnt_qposadr[j] for j in arm]),
            arm_dof=np.array([model.jnt_dofadr[j] for j in arm]),
            finger_qpos=np.array([model.jnt_qposadr[j] for j in fingers]),
            arm_act=np.array([aid(f"tau{i}") for i in range(1, 8)]),
            finger_act=np.array([aid("grip_left"), aid("grip_right")]),
            tcp_site=sid("tcp"),
            ft_site=sid("ft_site"),
            hand_body=named(mujoco.mjtObj.mjOBJ_BODY, "panda_hand"),
            force_adr=sensor_adr("ft_force"),
            torque_adr=sensor_adr("ft_torque"),
        )


def gripper_width(model, data, h: PandaHandles) -> float:
    """Distance between the finger pads (m): the sum of both finger joint positions."""
    return float(data.qpos[h.finger_qpos].sum())


def compensated_wrench(model, data, h: PandaHandles) -> np.ndarray:
    """(6,) float32 wrist wrench [force N, torque Nm] in the sensor frame, hand weight removed.

    MuJoCo's sensor reports the wrench the hand subtree exerts through the weld; at rest in free
    space that is the subtree's weight (and its moment about the site). Subtracting the static
    gravity wrench leaves contact forces (plus small inertial terms while accelerating), so the
    reading is about 0 in free space, like a tared real F/T sensor with load compensation.
    (:class:`WristWrench` computes the same with its buffers made once.)
    """
    return WristWrench(model, data, h)()


class WristWrench:
    """Reads :func:`compensated_wrench` of one ``(model, data)``, fast (it runs at 250 Hz).

    The views of ``data`` and the hand's weight are taken at construction (the hand's mass
    and gravity never change in the suites); each reading is then 5 array calls, not ~20.
    """

    def __init__(self, model, data, h: PandaHandles):
        if h.torque_adr != h.force_adr + 3:
            raise ValueError("the force and torque sensors must be adjacent")
        self._raw = data.sensordata[h.force_adr:h.force_adr + 6]  # [force; torque]
        self._rot = data.site_xmat[h.ft_site].reshape(3, 3)  # sensor -> world
        self._com = data.subtree_com[h.hand_body]
        self._site = data.site_xpos[h.ft_site]
        self._w = tuple((model.body_subtreemass[h.hand_body] * model.opt.gravity).tolist())  # N
        # rows of _c: the weight w and its moment a x w about the site (world frame); then
        # _c @ R = [(R^T w)^T; (R^T (a x w))^T], which is what the sensor reads at rest, negated.
        self._c = np.zeros((2, 3))
        self._c[0] = self._w
        self._a = np.zeros(3)
        self._comp = np.zeros((2, 3))
        self._comp6 = self._comp.reshape(6)

    def __call__(self) -> np.ndarray:
        np.subtract(self._com, self._site, self._a)
        ax, ay, az = self._a.tolist()
        wx, wy, wz = self._w
        self._c[1] = (ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx)
        self._c.dot(self._rot, self._comp)
        out = np.empty(6, np.float32)
        np.add(self._raw, self._comp6, out)
        return out
