"""MT-Dynamic as a Gymnasium env: API, streams and capture times, determinism, cameras."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mrest.envs  # noqa: F401  (registers the Gymnasium ids)
from mrest.envs.suites import SUITES
from mrest.envs.suites.dynamic import ENV_ID, PROPRIO_DIM, DynamicEnv, default_stages
from mrest.streams import validate_stages

SMALL = (24, 24)


@pytest.fixture(scope="module")
def env():
    e = DynamicEnv(image_size=SMALL)
    yield e
    e.close()


def test_registered_id_makes_the_env_and_passes_check_env():
    assert SUITES["dynamic"].env_id == ENV_ID and ENV_ID in gym.registry
    e = gym.make(ENV_ID, image_size=SMALL, render_mode="rgb_array")
    try:
        check_env(e.unwrapped, skip_render_check=False)
        e.reset(seed=0)
        frame = e.render()
        assert frame.shape == (*SMALL, 3) and frame.dtype == np.uint8 and frame.std() > 0
    finally:
        e.close()


def test_streams_and_default_stages(env):
    specs = env.sensor_specs
    assert specs["third_person_rgb"].shape == (*SMALL, 3)
    assert specs["turret_rgb"].dtype == "uint8" and specs["turret_rgb"].rate_hz == 30.0
    assert specs["force_torque"].shape == (6,) and specs["force_torque"].rate_hz == 250.0
    assert specs["proprio"].shape == (PROPRIO_DIM,) and specs["proprio"].rate_hz == 250.0
    assert env.stream_specs["action"].shape == (6,) and env.control_hz == 75.0
    stages = default_stages()
    validate_stages(stages, specs)
    assert [(s.name, s.rate_hz, s.streams, s.upstream) for s in stages] == [
        ("slow", 5.0, ("third_person_rgb",), ()),
        ("mid", 20.0, ("turret_rgb",), ("slow",)),
        ("fast", 75.0, ("force_torque", "proprio"), ("mid",)),
    ]


def test_capture_times_are_native_rates_from_episode_start(env):
    obs, _ = env.reset(seed=1)
    times: dict[str, list[int]] = {k: list(v["t_ns"][: v["n"]]) for k, v in obs.items()}
    for _ in range(30):  # 0.4 s
        obs, *_ = env.step(np.zeros(6, np.float32))
        for k, v in obs.items():
            assert v["data"].shape[1:] == env.sensor_specs[k].shape
            times[k] += list(v["t_ns"][: v["n"]])
    assert times["force_torque"] == [4_000_000 * j for j in range(len(times["force_torque"]))]
    assert times["proprio"] == times["force_torque"]
    assert len(times["force_torque"]) == 101  # 0 .. 400 ms inclusive
    cam = np.asarray(times["turret_rgb"])
    assert cam[0] == 0 and np.allclose(np.diff(cam), 1e9 / 30, atol=1e6)
    assert times["third_person_rgb"] == times["turret_rgb"]


def test_same_seed_same_episode_different_seed_different_layout():
    a, b = DynamicEnv(image_size=SMALL), DynamicEnv(image_size=SMALL)
    try:
        oa, ia = a.reset(seed=7)
        ob, ib = b.reset(seed=7)
        assert ia["instruction"] == ib["instruction"]
        rng = np.random.default_rng(0)
        for _ in range(15):
            act = rng.uniform(a.action_space.low, a.action_space.high).astype(np.float32)
            oa, *_ = a.step(act)
            ob, *_ = b.step(act)
            for k in oa:
                np.testing.assert_array_equal(oa[k]["data"], ob[k]["data"])
                assert np.all(np.isfinite(oa[k]["data"]))
        b.reset(seed=8)
        assert a.episode_meta()["block_xy"] != b.episode_meta()["block_xy"]
    finally:
        a.close()
        b.close()


def _in_view(env: DynamicEnv, camera: str, point: np.ndarray) -> bool:
    """Whether a world point projects inside the camera's image (pinhole, square image)."""
    m, d = env.sim.model, env.sim.data
    cid = m.camera(camera).id
    rel = d.cam_xmat[cid].reshape(3, 3).T @ (point - d.cam_xpos[cid])
    if rel[2] >= 0:  # behind the camera (it looks along -z)
        return False
    half = np.tan(np.radians(m.cam_fovy[cid]) / 2)
    return bool(abs(rel[0] / -rel[2]) < half and abs(rel[1] / -rel[2]) < half)


def test_turret_sees_blocks_only_when_close_third_person_always_sees_scene(env):
    for seed in range(5):
        env.reset(seed=seed)
        s = env.sim
        blocks = [s.block_pos(i) for i in range(2)]
        assert not any(_in_view(env, "turret", p) for p in blocks), seed
        x0, x1, y0, y1 = env.cfg.task.block_region  # every place a block can stand
        region = [np.array([x, y, env.cfg.task.table_top]) for x in (x0, x1) for y in (y0, y1)]
        for p in [*blocks, s.ball_pos(), s.ee_pos(), *region]:
            assert _in_view(env, "third_person", p), (seed, p)
    # near the grasp pose the target block is in the turret's view
    from mrest.envs.experts.dynamic_eval import DynamicEnvExpert

    env.reset(seed=0)
    expert = DynamicEnvExpert()
    expert.reset(env)
    seen = False
    for _ in range(250):
        env.step(expert.act(env))
        seen = seen or _in_view(env, "turret", env.sim.block_pos(env.layout.target))
    assert seen


def test_splits_change_colours_and_block_size():
    train = DynamicEnv(image_size=SMALL)
    visual = DynamicEnv(image_size=SMALL, split="heldout-visual")
    geometry = DynamicEnv(image_size=SMALL, split="heldout-geometry")
    try:
        seen_train = {c for s in range(10) for c in _colours(train, s)}
        seen_visual = {c for s in range(10) for c in _colours(visual, s)}
        assert seen_train == {"red", "blue"} and not seen_train & seen_visual
        assert geometry.cfg.task.block_half != train.cfg.task.block_half
        _, info = visual.reset(seed=3)
        assert visual.layout.colours[visual.layout.target] in info["instruction"]
    finally:
        for e in (train, visual, geometry):
            e.close()
    with pytest.raises(ValueError, match="split"):
        DynamicEnv(split="nope")


def _colours(env: DynamicEnv, seed: int) -> tuple[str, ...]:
    env.reset(seed=seed)
    return env.layout.colours


def _pixels_wide(env: DynamicEnv, camera: str, point: np.ndarray, width_m: float) -> float:
    """How many pixels an object ``width_m`` wide at ``point`` spans (pinhole, square image)."""
    m, d = env.sim.model, env.sim.data
    cid = m.camera(camera).id
    depth = -(d.cam_xmat[cid].reshape(3, 3).T @ (point - d.cam_xpos[cid]))[2]
    focal_px = env.cfg.task.image_size[0] / 2 / np.tan(np.radians(m.cam_fovy[cid]) / 2)
    return float(focal_px * width_m / depth)


def test_the_camera_shows_the_blocks_large_enough_and_old_recordings_keep_their_view():
    from dataclasses import asdict

    from mrest.envs.robot.ballbot_task import TABLE_VIEW_POS, THIRD_PERSON_POS
    from mrest.envs.suites import config_from_record

    new = DynamicEnv(image_size=(96, 96))
    record = asdict(new.cfg)
    assert tuple(record["task"]["third_person_pos"]) == TABLE_VIEW_POS
    del record["task"]["third_person_pos"], record["task"]["third_person_target"]
    v1 = config_from_record("dynamic", record)  # a version-1 recording: no camera fields
    assert v1.task.third_person_pos == THIRD_PERSON_POS
    old = DynamicEnv(config=v1)
    try:
        for seed in range(5):
            widths = []
            for e in (new, old):
                e.reset(seed=seed)
                widths.append(min(_pixels_wide(e, "third_person", e.sim.block_pos(i),
                                               2 * e.cfg.task.block_half[0]) for i in range(2)))
            assert widths[0] >= 3.5 and widths[1] <= 2.0 and widths[0] > 2 * widths[1], widths
    finally:
        new.close()
        old.close()
