"""A ballbot mobile manipulator in MuJoCo: a tall body balancing on one ball, plus an arm.

Model (world frame, the robot faces +x and does not yaw):

* ``ball``: a sphere whose centre slides in x and y (``base_x``, ``base_y``). Rolling without
  slip is folded into the slide joints: the ball's rotational inertia is the slides' armature
  (``I / r^2``) and it touches nothing, which keeps the contact model out of the balance loop.
* ``torso``: hinged at the ball centre about x (``torso_roll``) and y (``torso_pitch``). The
  two ball motors sit between ball and torso, so each drive is a fixed tendon that pushes the
  ball with ``tau / r`` and the torso back with ``-tau`` (the reaction torque a real ballbot
  feels). The balance controller (``ballbot_control``) commands these two torques.
* ``turret``: a head on top of the torso carrying the first-person camera ``turret``, pitched
  down so that far objects are below its view and near ones come into it.
* arm: a telescoping Cartesian arm in the torso frame (slides ``arm_x``, ``arm_y``,
  ``arm_z``, PD servos with velocity feed-forward computed by the controller) ending in a
  wrist body whose site ``ft_site`` carries a 6-axis force-torque sensor, a palm pad and two
  parallel fingers (``finger_l``, ``finger_r``) closing along y. The task-space controller
  solves the arm's kinematics exactly at every physics step, so the end effector follows a
  world-frame target while the torso leans.

The model is an MJCF fragment builder: :func:`robot_xml` returns the ``<worldbody>`` body and
the ``<tendon>``/``<actuator>``/``<sensor>`` elements so that a suite can put it in a scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BallbotConfig:
    """Physical dimensions and actuator limits of the ballbot (SI units)."""

    ball_radius: float = 0.10
    """Radius of the ball the robot balances on."""
    ball_mass: float = 2.0
    """Mass of the ball."""
    torso_mass: float = 12.0
    """Mass of the torso cylinder (the inverted pendulum)."""
    torso_radius: float = 0.11
    """Radius of the torso cylinder."""
    torso_height: float = 0.85
    """Height of the torso top above the ball centre."""
    shoulder_height: float = 0.50
    """Height of the arm's mount above the ball centre."""
    ball_torque_limit: float = 40.0
    """Limit of each ball motor (N m)."""
    arm_x_range: tuple[float, float] = (0.10, 0.50)
    """Reach of the forward slide, from the torso axis (m)."""
    arm_y_range: tuple[float, float] = (-0.15, 0.15)
    """Range of the lateral slide (m)."""
    arm_z_range: tuple[float, float] = (-0.30, 0.10)
    """Range of the vertical slide, from the shoulder (m)."""
    arm_kp: float = 3000.0
    """Stiffness of the arm slide servos (N/m)."""
    arm_kv: float = 100.0
    """Damping of the arm slide servos (N s/m)."""
    arm_force: float = 200.0
    """Force limit of each arm slide motor (N)."""
    gripper_open: float = 0.05
    """Half-opening of the open gripper: each finger's distance from the centre (m)."""
    gripper_kp: float = 400.0
    """Stiffness of the finger servos (N/m); with the force limit it sets the grip force."""
    gripper_force: float = 12.0
    """Force limit of each finger servo (N)."""
    finger_half_height: float = 0.02
    """Half height of each finger pad (m); with the grip force it sets how well a closing
    grasp straightens a block that has started to tip."""
    palm_half_height: float = 0.008
    """Half height of the palm pad (m): a narrow pad pushes a block at one height, so a block
    pushed above its centre of mass tips instead of sliding."""
    ee_offset: float = 0.025
    """Distance from the wrist (palm plane) to the grasp point between the fingertips (m)."""
    turret_pitch_deg: float = 68.0
    """Downward pitch of the turret camera (degrees): it sees the floor just ahead of the
    robot, so blocks a metre away are above its view until the robot is close."""
    turret_fovy_deg: float = 50.0
    """Vertical field of view of the turret camera (degrees)."""


def robot_xml(cfg: BallbotConfig, start_xy: tuple[float, float] = (0.0, 0.0)) -> dict[str, str]:
    """MJCF pieces of the robot: ``body``, ``tendon``, ``actuator``, ``sensor``, ``default``."""
    r = cfg.ball_radius
    ball_armature = 0.4 * cfg.ball_mass  # I / r^2 of a solid sphere, seen by the slide joints
    th = cfg.torso_height
    sh = cfg.shoulder_height
    tr = cfg.torso_radius
    g = cfg.gripper_open
    fh = cfg.finger_half_height
    ph = cfg.palm_half_height
    pitch = cfg.turret_pitch_deg
    # A camera looks along its -z: image right = world -y, image up tilted back by `pitch`,
    # so it looks along +x and down by `pitch`.
    p = math.radians(pitch)
    cam_xy = f"0 -1 0 {math.sin(p):.5f} 0 {math.cos(p):.5f}"
    body = f"""
    <body name="ball" pos="{start_xy[0]} {start_xy[1]} {r}">
      <joint name="base_x" type="slide" axis="1 0 0" damping="1.0" armature="{ball_armature}"/>
      <joint name="base_y" type="slide" axis="0 1 0" damping="1.0" armature="{ball_armature}"/>
      <geom name="ball" type="sphere" size="{r}" mass="{cfg.ball_mass}" material="ball"
            contype="0" conaffinity="0"/>
      <body name="torso" pos="0 0 0">
        <joint name="torso_roll" type="hinge" axis="1 0 0" damping="0.05"/>
        <joint name="torso_pitch" type="hinge" axis="0 1 0" damping="0.05"/>
        <geom name="torso" type="cylinder" fromto="0 0 {r + 0.02} 0 0 {th}" size="{tr}"
              mass="{cfg.torso_mass}" material="torso" contype="2" conaffinity="1"/>
        <geom name="neck" type="cylinder" fromto="0 0 {th} 0 0 {th + 0.05}" size="0.04"
              mass="0.3" material="dark" contype="0" conaffinity="0"/>
        <body name="turret" pos="0 0 {th + 0.1}">
          <geom name="turret" type="box" size="0.07 0.09 0.05" mass="0.8" material="dark"
                contype="0" conaffinity="0"/>
          <camera name="turret" pos="0.13 0 -0.02" xyaxes="{cam_xy}"
                  fovy="{cfg.turret_fovy_deg}"/>
        </body>
        <body name="shoulder" pos="{tr} 0 {sh}">
          <geom name="shoulder" type="box" size="0.03 0.05 0.04" mass="0.4" material="dark"
                contype="0" conaffinity="0"/>
          <body name="arm_x_link" pos="0 0 0">
            <joint name="arm_x" type="slide" axis="1 0 0" range="{cfg.arm_x_range[0]}
                   {cfg.arm_x_range[1]}" limited="true" damping="2" armature="0.1"/>
            <geom name="arm_beam" type="box" pos="-0.2 0 0" size="0.2 0.018 0.018" mass="0.4"
                  material="arm" contype="0" conaffinity="0"/>
            <body name="arm_y_link" pos="0 0 0">
              <joint name="arm_y" type="slide" axis="0 1 0" range="{cfg.arm_y_range[0]}
                     {cfg.arm_y_range[1]}" limited="true" damping="2" armature="0.1"/>
              <geom name="arm_carriage" type="box" size="0.025 0.025 0.025" mass="0.2"
                    material="arm" contype="0" conaffinity="0"/>
              <body name="arm_z_link" pos="0 0 0">
                <joint name="arm_z" type="slide" axis="0 0 1" range="{cfg.arm_z_range[0]}
                       {cfg.arm_z_range[1]}" limited="true" damping="2" armature="0.1"/>
                <geom name="arm_post" type="box" pos="0 0 0.1" size="0.012 0.012 0.1"
                      mass="0.15" material="arm" contype="0" conaffinity="0"/>
                <body name="wrist" pos="0 0 0">
                  <site name="ft_site" pos="0 0 0" size="0.01"/>
                  <geom name="palm" type="box" pos="-0.004 0 0" size="0.006 0.045 {ph}"
                        mass="0.08" material="gripper" contype="1" conaffinity="1"
                        solref="0.01 1" friction="1 0.005 0.0001"/>
                  <site name="ee" pos="{cfg.ee_offset} 0 0" size="0.006" rgba="1 1 0 0.5"/>
                  <body name="finger_l" pos="0 0 0">
                    <joint name="finger_l" type="slide" axis="0 1 0" range="0 {g}"
                           limited="true" damping="1" armature="0.01"/>
                    <geom name="finger_l" type="box" pos="0.04 0.006 0" size="0.04 0.006 {fh}"
                          mass="0.03" material="gripper" contype="1" conaffinity="1"
                          friction="1.5 0.005 0.0001" solref="0.005 1"/>
                  </body>
                  <body name="finger_r" pos="0 0 0">
                    <joint name="finger_r" type="slide" axis="0 -1 0" range="0 {g}"
                           limited="true" damping="1" armature="0.01"/>
                    <geom name="finger_r" type="box" pos="0.04 -0.006 0" size="0.04 0.006 {fh}"
                          mass="0.03" material="gripper" contype="1" conaffinity="1"
                          friction="1.5 0.005 0.0001" solref="0.005 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""
    tendon = f"""
    <fixed name="drive_x">
      <joint joint="base_x" coef="{1.0 / r}"/>
      <joint joint="torso_pitch" coef="-1"/>
    </fixed>
    <fixed name="drive_y">
      <joint joint="base_y" coef="{1.0 / r}"/>
      <joint joint="torso_roll" coef="1"/>
    </fixed>"""
    lim = cfg.ball_torque_limit
    actuator = f"""
    <motor name="drive_x" tendon="drive_x" ctrlrange="{-lim} {lim}" ctrllimited="true"/>
    <motor name="drive_y" tendon="drive_y" ctrlrange="{-lim} {lim}" ctrllimited="true"/>
    <motor name="arm_x" joint="arm_x" ctrlrange="{-cfg.arm_force} {cfg.arm_force}"/>
    <motor name="arm_y" joint="arm_y" ctrlrange="{-cfg.arm_force} {cfg.arm_force}"/>
    <motor name="arm_z" joint="arm_z" ctrlrange="{-cfg.arm_force} {cfg.arm_force}"/>
    <position name="finger_l" joint="finger_l" kp="{cfg.gripper_kp}" kv="5"
              ctrlrange="0 {g}" ctrllimited="true" forcerange="{-cfg.gripper_force}
              {cfg.gripper_force}" forcelimited="true"/>
    <position name="finger_r" joint="finger_r" kp="{cfg.gripper_kp}" kv="5"
              ctrlrange="0 {g}" ctrllimited="true" forcerange="{-cfg.gripper_force}
              {cfg.gripper_force}" forcelimited="true"/>"""
    sensor = """
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>"""
    return {"body": body, "tendon": tendon, "actuator": actuator, "sensor": sensor}


ROBOT_MATERIALS = """
    <material name="ball" rgba="0.15 0.15 0.15 1"/>
    <material name="torso" rgba="0.75 0.75 0.78 1"/>
    <material name="dark" rgba="0.25 0.25 0.3 1"/>
    <material name="arm" rgba="0.6 0.62 0.65 1"/>
    <material name="gripper" rgba="0.3 0.3 0.32 1"/>"""
"""Materials the robot's geoms refer to; put them in the scene's ``<asset>``."""
