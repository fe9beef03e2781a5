"""The contract every registered suite keeps (parametrised over the suite registry)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import mrest.envs  # noqa: F401  (registers ids, sets MUJOCO_GL)
from mrest.envs.suites import SUITES
from mrest.streams import StageSpec, validate_stages

# every suite a user can gym.make; test modules register stand-in suites without Gymnasium ids
# (tests/eval/reach_env.py), and whether they are registered yet depends on collection order
SUITE_NAMES = sorted(name for name, info in SUITES.items() if info.env_ids)
SIM_SECONDS = 1.0


def _make(name: str):
    return gym.make(SUITES[name].env_id).unwrapped


def _rollout(env, seed: int, n_ticks: int):
    """Observations of a reset plus ``n_ticks`` steps with seeded random actions."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(n_ticks):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        out.append(obs)
        if term or trunc:
            break
    return out


@pytest.fixture(scope="module", params=SUITE_NAMES)
def suite_env(request):
    env = _make(request.param)
    yield request.param, env
    env.close()


def test_registry_is_not_empty():
    assert "coarse" in SUITES


def test_check_env_on_the_registered_id(suite_env):
    from gymnasium.utils.env_checker import check_env

    name, _ = suite_env
    env = gym.make(SUITES[name].env_id)  # as users make it, wrappers included
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_reset_has_one_sample_of_every_stream_at_t0(suite_env):
    _, env = suite_env
    obs, info = env.reset(seed=3)
    assert set(obs) == set(env.sensor_specs)
    for name, o in obs.items():
        assert o["n"] == 1, name
        assert o["t_ns"][0] == 0, name
        spec = env.stream_specs[name]
        assert o["data"].shape[1:] == spec.shape and o["data"].dtype == np.dtype(spec.dtype)
    assert isinstance(env.instruction, str) and env.instruction
    assert env.split == "train" and env.task


def test_same_seed_same_trajectory_and_finite(suite_env):
    name, env = suite_env
    n = int(0.3 * env.control_hz)
    a = _rollout(env, 11, n)
    other = _make(name)
    try:
        b = _rollout(other, 11, n)
    finally:
        other.close()
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        for s in oa:
            assert oa[s]["n"] == ob[s]["n"]
            np.testing.assert_array_equal(oa[s]["t_ns"], ob[s]["t_ns"])
            np.testing.assert_array_equal(oa[s]["data"], ob[s]["data"], err_msg=s)
            assert np.all(np.isfinite(oa[s]["data"])), s
    c = _rollout(env, 12, 3)
    assert any(not np.array_equal(c[0][s]["data"], a[0][s]["data"]) for s in c[0])


def test_capture_times_monotonic_within_ticks_and_at_native_rates(suite_env):
    _, env = suite_env
    n_ticks = int(SIM_SECONDS * env.control_hz)
    obs, _ = env.reset(seed=5)
    times = {s: [int(o["t_ns"][0])] for s, o in obs.items()}
    prev_tick = 0
    for _ in range(n_ticks):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        tick = info["t_ns"]
        assert tick == env.time_ns
        for s, o in obs.items():
            t = o["t_ns"][: o["n"]]
            assert np.all(o["t_ns"][o["n"]:] == -1)
            # Samples returned at tick k were captured in (tau_{k-1}, tau_k].
            assert np.all((t > prev_tick) & (t <= tick)), (s, t, prev_tick, tick)
            times[s].extend(int(x) for x in t)
        prev_tick = tick
        if term or trunc:
            break
    duration_s = prev_tick / 1e9
    for s, ts in times.items():
        arr = np.array(ts)
        assert np.all(np.diff(arr) > 0), s
        rate = env.stream_specs[s].rate_hz
        expected = duration_s * rate + 1
        assert abs(len(arr) - expected) <= 2, (s, len(arr), expected)


def test_suite_metadata_is_json_and_consistent(suite_env):
    _, env = suite_env
    meta = json.loads(json.dumps(env.suite_metadata()))
    assert meta["suite"] == env.suite_name
    assert {s["name"] for s in meta["streams"]} == set(env.stream_specs)
    assert "action" in env.stream_specs
    stages = tuple(StageSpec.from_dict(d) for d in meta["default_stages"])
    validate_stages(stages, env.stream_specs)
    assert [s.name for s in stages] == ["slow", "mid", "fast"]
    assert env.action_space.shape == env.stream_specs["action"].shape


def test_render_rgb_array():
    env = gym.make(SUITES["coarse"].env_id, render_mode="rgb_array").unwrapped
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.std() > 5  # not a blank image
    finally:
        env.close()
