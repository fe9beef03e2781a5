"""The MT-Dynamic scripted expert: succeeds, reacts through the force-torque signal, and
its rate-limited versions hold observations and actions between updates."""

from __future__ import annotations

import numpy as np
import pytest

from mrest.envs.experts.dynamic import DynamicExpert, ExpertObservation, Phase
from mrest.envs.experts.dynamic_eval import DynamicEnvExpert, run_expert_episode
from mrest.envs.suites.dynamic import DynamicEnv, make_expert
from mrest.schedule import tick_time_ns


@pytest.fixture(scope="module")
def env():
    e = DynamicEnv(image_size=(8, 8))
    yield e
    e.close()


def test_full_rate_expert_succeeds_and_detects_contact_through_force_torque(env):
    for seed in range(3):
        ep = run_expert_episode(env, make_expert(env), seed)
        assert ep.success and not ep.robot_fell, ep
        assert ep.first_contact_s is not None and ep.detected_s is not None
        # seen within two control ticks of the first touch (FT sampled at 250 Hz)
        assert -1e-9 <= ep.detected_s - ep.first_contact_s <= 2 / 75 + 0.004, ep


def test_contact_is_only_watched_while_cruising_in_the_guarded_move():
    ex = DynamicExpert()

    def obs(t: float, fx: float) -> ExpertObservation:
        return ExpertObservation(t, np.array([fx, 0, 1.4, 0, 0, 0]), np.zeros(3),
                                 np.array([-0.4, 0.0, 0.1]), np.array([0.1, 0.0, 0.46]))

    ex.phase, ex._phase_t = Phase.APPROACH, 0.0
    assert not ex.in_contact(obs(0.1, 20.0))  # a big force outside the guarded move
    ex.phase, ex._phase_t = Phase.DASH, 1.0
    assert not ex.in_contact(obs(1.05, 20.0))  # still ramping up: own acceleration
    ex._cruise_t = 1.08  # full speed commanded here
    assert not ex.in_contact(obs(1.12, 20.0))  # settling after the last velocity step
    assert not ex.in_contact(obs(1.15, 0.1))  # tare taken here
    assert not ex.in_contact(obs(1.16, 0.1 + 0.9 * ex.cfg.contact_force))
    assert ex.in_contact(obs(1.17, 0.1 + 1.1 * ex.cfg.contact_force))


def test_rate_limited_expert_updates_only_at_its_rate(env):
    env.reset(seed=0)
    expert = DynamicEnvExpert(update_hz=5.0)
    expert.reset(env)
    calls: list[float] = []
    inner = expert.expert.act
    expert.expert.act = lambda o: (calls.append(o.t_s), inner(o))[1]
    actions = []
    for _ in range(75):  # 1 s of control ticks
        actions.append(expert.act(env))
        env.step(actions[-1])
    # one update per 200 ms, at the first control tick at or after k / 5 s
    assert len(calls) == 5
    expected = [int(tick_time_ns(k, 5.0)) for k in range(5)]
    ticks = [int(tick_time_ns(j, 75.0)) for j in range(75)]
    firsts = [next(t for t in ticks if t >= e) / 1e9 for e in expected]
    np.testing.assert_allclose(calls, firsts)
    for a, b in zip(actions[:15], actions[1:15], strict=False):
        np.testing.assert_array_equal(a, b)  # held between updates


def test_slow_reaction_pushes_the_block_over(env):
    """The suite's premise, on fixed seeds: 5 Hz reaction loses blocks the 75 Hz one keeps."""
    slow = [run_expert_episode(env, DynamicEnvExpert(update_hz=5.0), s) for s in range(4)]
    assert sum(e.success for e in slow) <= 2
    assert max(e.max_block_tilt_deg for e in slow) > 45.0  # toppled, not just tilted


def test_episode_records_the_named_block_for_keypoint_labels_until_the_hand_touches_it(env):
    from mrest.train.keypoint_labels import episode_keypoints

    ep = run_expert_episode(env, make_expert(env), 1)
    meta, lay = env.episode_meta(), env.layout
    first, other = meta["objects"]
    assert first["colour"] == lay.colours[lay.target] and first["colour"] in env.instruction
    assert first["pose"][:2] == list(lay.block_xy[lay.target])
    assert other["pose"][:2] == list(lay.block_xy[1 - lay.target])
    touch_ns = meta["target_moved_ns"]
    assert touch_ns is not None and touch_ns == round(ep.first_contact_s * 1e9)
    kp = episode_keypoints(meta)
    np.testing.assert_allclose(kp.xy[0], lay.block_xy[lay.target], atol=1e-6)
    # the object label holds for images before the touch and not after; there is no goal
    assert kp.at(np.array([0, touch_ns - 1, touch_ns]))[:, 0].tolist() == [True, True, False]
    assert not kp.at(np.array([0]))[0, 1]
    assert env.suite_metadata()["tcp_xy"] == {"stream": "proprio", "index": [0, 1]}
