"""No NaN / inf action reaches a robot: limits, the stepper's output check, the executor's trip.

The poisoned checkpoint is written through the real save path (``save_checkpoint``) with a NaN
in the action head's bias, so it loads like any checkpoint and only its outputs are bad.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from staged_convnet import StagedConvNet, coarse_like_streams

from mrest.cli import main
from mrest.runtime.executor import Executor, ExecutorConfig
from mrest.runtime.robots.base import ActionLimits
from mrest.runtime.robots.replay import ReplayRobot
from mrest.runtime.stepper import NonFiniteOutput, PolicyStepper
from mrest.runtime.watchdog import WatchdogConfig

torch.set_num_threads(1)
LOOSE = WatchdogConfig(stale_periods=50, max_consecutive_misses=10**6)


def poison(module: torch.nn.Module, name: str) -> None:
    with torch.no_grad():
        dict(module.named_parameters())[name].fill_(float("nan"))


@pytest.fixture(scope="module")
def poisoned_checkpoint(runtime_checkpoint, tmp_path_factory):
    from mrest.checkpoints.store import load_policy, save_checkpoint
    from mrest.configs import Config

    ckpt, data, clip = runtime_checkpoint
    policy = load_policy(ckpt, vlm_path=str(clip))
    doc = policy.checkpoint_document
    poison(policy, "head.mlp.0.bias")
    vlm_build = {k: v for k, v in doc["vlm"].items() if k != "identity"}
    out = save_checkpoint(tmp_path_factory.mktemp("poisoned") / "checkpoint", policy,
                          Config.from_dict(doc["config"]), vlm_build, doc["suite"],
                          doc["progress"])
    return out, data, clip


@pytest.mark.parametrize("desired", [[np.nan, 0.0, 0.5], [np.inf, 0.0, 0.5],
                                     [0.0, -np.inf, 0.5]])
def test_clip_target_keeps_the_previous_target_on_non_finite_input(desired):
    limits = ActionLimits((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0), 0.5)
    prev = np.array([0.1, 0.2, 0.3])
    out = limits.clip_target(prev, np.array(desired), 0.01)
    assert np.isfinite(out).all() and np.allclose(out, prev)


def test_robots_refuse_non_finite_actions_and_hold():
    from mrest.runtime.robots.sim import SimRobot

    specs = coarse_like_streams()
    robot = ReplayRobot.periodic(specs, {"force_torque": np.zeros((1, 6), np.float32)})
    robot.apply_action(np.array([0.01, 0.0, 0.0, 1.0]), 0)
    before = robot.commands[-1].target.copy()
    cmd = robot.apply_action(np.array([np.nan, 0.0, 0.0, 1.0]), 1)
    assert robot.held and robot.rejected_actions == 1
    assert np.isfinite(cmd.target).all() and np.allclose(cmd.target, before)
    sim = SimRobot()  # not started: apply_action only decides what it would send
    sim.apply_action(np.array([1e300, 0.0, 0.0, 1.0]), 0)  # finite, but inf in float32
    assert sim.held and sim.rejected_actions == 1


def test_stepper_rejects_a_non_finite_output_unpublished():
    policy = StagedConvNet()
    poison(policy, "fast_net.2.bias")
    stepper = PolicyStepper(policy, policy.streams, check_finite=True)
    for name, spec in policy.streams.items():
        stepper.observe(name, 0, np.zeros(spec.shape, spec.dtype))
    stepper.run_tick("slow", 0)
    stepper.run_tick("mid", 0)
    with pytest.raises(NonFiniteOutput, match="'fast'"):
        stepper.run_tick("fast", 0)
    assert stepper.nonfinite_outputs == {"slow": 0, "mid": 0, "fast": 1}
    assert stepper.outputs["fast"].newest() is None


def test_poisoned_checkpoint_on_the_replay_robot_trips_and_holds(poisoned_checkpoint,
                                                                 tmp_path, capsys):
    ckpt, data, clip = poisoned_checkpoint
    out = tmp_path / "out"
    rc = main(["run", "--checkpoint", str(ckpt), "--robot", "replay", "--data", str(data),
               "--duration", "1.5", "--out", str(out), "--vlm-path", str(clip),
               "--stale-periods", "50", "--max-misses", "1000", "--precision", "fp32"])
    err = capsys.readouterr().err
    assert rc == 1, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["trip"]["cause"] == "nonfinite_output" and m["trip"]["source"] == "fast"
    assert m["rejected_nonfinite_outputs"]["fast"] >= 1
    assert m["stages"]["fast"]["nonfinite_outputs"] >= 1
    assert m["settings"]["robot"]["rejected_actions"] == 0  # none ever reached the robot
    assert "non-finite output" in err and "held position" in err


def test_poisoned_policy_on_the_sim_robot_trips_and_holds():
    from mrest.runtime.robots.sim import SimRobot, SimRobotConfig

    robot = SimRobot(config=SimRobotConfig(max_duration_s=10.0))
    try:
        policy = StagedConvNet(streams=robot.stream_specs)
        poison(policy, "fast_net.2.bias")
        res = Executor(policy, robot, ExecutorConfig(watchdog=LOOSE)).run(3.0)
    finally:
        robot.stop()
    assert res.trip is not None and res.trip.cause == "nonfinite_output", res.trip
    assert robot.held and robot.rejected_actions == 0
    assert res.summary()["rejected_nonfinite_outputs"]["fast"] == 1
    assert res.duration_s < 2.5  # stopped at the first bad action, not at the end
