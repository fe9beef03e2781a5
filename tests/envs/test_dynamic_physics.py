"""Physics of the MT-Dynamic ballbot: balance, velocity tracking, task-space arm, toppling."""

from __future__ import annotations

import numpy as np
import pytest

from mrest.envs.robot.ballbot_control import BASE_JOINTS, dof_indices
from mrest.envs.robot.ballbot_task import BallbotPickSim, EpisodeLayout

LAYOUT = EpisodeLayout(start_xy=(-1.0, 0.0), block_xy=((0.15, -0.2), (0.15, 0.2)),
                       colours=("red", "blue"), target=0)


@pytest.fixture(scope="module")
def sim() -> BallbotPickSim:
    return BallbotPickSim()


def run(sim: BallbotPickSim, seconds: float, ee_vel=(0, 0, 0), base_vel=(0, 0), grip=0.0,
        until=None) -> None:
    sim.command(np.asarray(ee_vel), np.asarray(base_vel), grip)
    for _ in range(round(seconds * sim.cfg.physics_hz)):
        sim.physics_step()
        if until is not None and until():
            return


def test_open_loop_is_unstable_and_lqr_stabilises_the_linearised_model(sim):
    # imported here, after mrest.envs has chosen the GL backend (EGL) for every test module
    import mujoco

    m = sim.model
    d = mujoco.MjData(m)
    d.qpos[:] = sim.data.qpos
    sim.reset(LAYOUT)
    nv = m.nv
    a = np.zeros((2 * nv, 2 * nv))
    b = np.zeros((2 * nv, m.nu))
    mujoco.mjd_transitionFD(m, sim.data, 1e-6, True, a, b, None, None)
    dofs = dof_indices(m, BASE_JOINTS)
    rows = np.concatenate([dofs, nv + dofs])
    a_r, b_r = a[np.ix_(rows, rows)], b[np.ix_(rows, [0, 1])]
    # an inverted pendulum: some open-loop mode grows
    assert np.abs(np.linalg.eigvals(a_r)).max() > 1.0
    assert np.abs(np.linalg.eigvals(a_r - b_r @ sim.balance.gain)).max() < 1.0


def test_balances_upright_when_idle_and_after_a_shove(sim):
    sim.reset(LAYOUT)
    run(sim, 0.5)
    torso = sim.model.body("torso").id
    sim.data.xfrc_applied[torso, 0] = 60.0  # a 60 N shove for 0.1 s
    run(sim, 0.1)
    sim.data.xfrc_applied[torso] = 0.0
    peak = 0.0
    for _ in range(int(1.5 * sim.cfg.physics_hz)):
        sim.physics_step()
        peak = max(peak, float(np.abs(sim.tilt()).max()))
    assert not sim.fallen()
    assert np.degrees(peak) > 1.0  # the shove did something
    assert np.degrees(np.abs(sim.tilt()).max()) < 3.0
    assert np.abs(sim.base_vel()).max() < 0.1


def test_base_follows_velocity_command_and_stops(sim):
    sim.reset(LAYOUT)
    x0 = sim.ball_xy()
    run(sim, 1.5, base_vel=(0.3, -0.2))
    v = sim.base_vel()
    assert v[0] == pytest.approx(0.3, abs=0.1) and v[1] == pytest.approx(-0.2, abs=0.1)
    run(sim, 1.5)
    moved = sim.ball_xy() - x0
    assert moved[0] > 0.25 and moved[1] < -0.15
    assert np.abs(sim.base_vel()).max() < 0.1
    assert not sim.fallen()


def test_end_effector_holds_world_target_while_base_rolls(sim):
    sim.reset(LAYOUT)
    target = sim.ee_target.copy()
    # the base rolls forward while the hand stays put in the world: the arm retracts
    run(sim, 0.6, base_vel=(0.15, 0.0))
    assert np.linalg.norm(sim.ball_xy() - np.asarray(LAYOUT.start_xy)) > 0.03
    assert np.linalg.norm(sim.ee_pos() - target) < 0.01
    run(sim, 0.4, ee_vel=(0.0, 0.0, -0.1))
    assert sim.ee_pos()[2] == pytest.approx(target[2] - 0.04, abs=0.01)


def test_gripper_opens_and_closes(sim):
    sim.reset(LAYOUT)
    assert sim.gripper_width() == pytest.approx(2 * sim.cfg.ball.gripper_open, abs=1e-3)
    run(sim, 0.2, grip=1.0)
    assert sim.gripper_width() < 0.01


def test_block_topples_when_pushed_without_reaction(sim):
    """The task's premise: keep pushing after contact and the block falls over."""
    sim.reset(LAYOUT)
    block = sim.block_pos(0)
    sim.ee_target = np.array([block[0] - 0.12, block[1], block[2] + 0.01])
    run(sim, 0.8, base_vel=((block[0] - 0.42 - sim.ball_xy()[0]) / 0.8, 0.0))
    run(sim, 1.0, ee_vel=(0.5, 0.0, 0.0), until=lambda: sim.hand_touches(0))
    assert sim.hand_touches(0)
    run(sim, 0.15, ee_vel=(0.5, 0.0, 0.0))  # 150 ms of pushing without reacting
    run(sim, 0.6)
    assert sim.block_tilt_deg(0) > 45.0
