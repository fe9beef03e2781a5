"""MT-Coarse specifics: sensors, limits, tasks and the expert (the generic contract is in
test_suite_contract.py)."""

from __future__ import annotations

import numpy as np
import pytest

import mrest.envs  # noqa: F401
from mrest.envs import objects as lib
from mrest.envs.expert_eval import run_expert_episode
from mrest.envs.experts.pick_place import PickPlaceExpert
from mrest.envs.suites.coarse import CoarseEnv, make_config


@pytest.fixture(scope="module")
def env():
    e = CoarseEnv()
    yield e
    e.close()


def _last(obs, stream):
    o = obs[stream]
    return o["data"][o["n"] - 1]


def _hold(env, n, action=(0, 0, 0, -1)):
    obs = None
    for _ in range(n):
        obs, *_ = env.step(np.array(action, np.float32))
    return obs


def test_force_torque_is_near_zero_in_free_space(env):
    env.reset(seed=1)
    obs = _hold(env, 40)
    ft = _last(obs, "force_torque")
    assert np.linalg.norm(ft[:3]) < 0.5, ft
    assert np.linalg.norm(ft[3:]) < 0.05, ft


def test_force_torque_sees_pressing_on_the_table(env):
    env.reset(seed=1)
    obs = _hold(env, 60, action=(0, 0, -0.01, 1))
    assert np.linalg.norm(_last(obs, "force_torque")[:3]) > 2.0


def test_proprio_is_tcp_and_gripper_width(env):
    env.reset(seed=2)
    obs = _hold(env, 30)
    p = _last(obs, "proprio")
    np.testing.assert_allclose(p[:3], env.privileged_state()["tcp"], atol=0.01)
    assert p[3] == pytest.approx(0.08, abs=0.003)
    obs = _hold(env, 40, action=(0, 0, 0, 1))
    assert _last(obs, "proprio")[3] < 0.01


def test_workspace_and_speed_limits_hold(env):
    env.reset(seed=3)
    cfg = env.cfg
    prev = env.sim.target.copy()
    for _ in range(150):
        env.step(np.array([10.0, 10.0, 10.0, -1.0], np.float32))  # clipped to max_delta
        step = env.sim.target - prev
        assert np.all(step <= cfg.max_delta + 1e-9)
        prev = env.sim.target.copy()
    tcp = env.privileged_state()["tcp"]
    assert np.all(tcp <= np.array(cfg.workspace_high) + 0.01), tcp


@pytest.mark.parametrize("split", lib.SPLITS)
def test_episode_targets_belong_to_their_split(split):
    e = CoarseEnv(split=split, blank_cameras=True)
    try:
        for seed in range(5):
            e.reset(seed=seed)
            target = e.episode.target
            assert lib.object_split(target) == split
            assert target.description in e.instruction
            for p in e.episode.placements[1:]:
                assert (p.obj.color, p.obj.category) != (target.color, target.category)
            assert 3 <= len(e.episode.placements) - 1 <= 5
    finally:
        e.close()


def test_splits_are_disjoint_in_what_they_hold_out():
    train = lib.TRAIN_POOL
    assert not set(lib.HELDOUT_COLORS) & set(train.colors)
    assert not set(lib.HELDOUT_TEXTURES) & set(train.textures)
    assert not set(lib.HELDOUT_CATEGORIES) & set(train.categories)
    assert not set(lib.HELDOUT_SIZES) & set(train.sizes)
    assert all(lib.object_split(o) == "train" for o in train.all_specs())
    for split in ("heldout-visual", "heldout-geometry"):
        objs = lib.split_objects(split)
        assert objs and all(lib.object_split(o) == split for o in objs)


@pytest.mark.parametrize("task", ["pick_place", "pick_up", "push"])
def test_expert_solves_a_train_episode_of_each_task(task):
    e = CoarseEnv(task=task, blank_cameras=True)
    try:
        r = run_expert_episode(e, PickPlaceExpert(), seed=7)
        assert r["success"], r
        assert r["sim_s"] < e.cfg.episode_s
        # the object was moved, after the start and before the end: keypoint labels hold
        # for every image before that moment
        moved = e.episode_meta()["target_moved_ns"]
        assert moved is not None and 0 < moved <= e.time_ns
    finally:
        e.close()


def test_push_episodes_target_blocks_with_a_free_path():
    e = CoarseEnv(task="push", blank_cameras=True)
    try:
        for seed in range(4):
            e.reset(seed=seed)
            ep = e.episode
            assert ep.target.category == "block" and ep.goal in ("bin", "plate")
            assert ep.goal in e.instruction
            assert "push" in e.instruction or "slide" in e.instruction
            x0, y0, _ = ep.placements[0].pose
            for p in ep.placements[1:]:
                # nothing sits in the strip the block is pushed along
                ahead = (p.pose[1] - y0) * np.sign(ep.receptacles[ep.goal][1] - y0)
                if -0.05 < ahead < 0.12:
                    assert abs(p.pose[0] - x0) > ep.target.footprint.radius
    finally:
        e.close()


def test_success_test_is_false_at_reset(env):
    for seed in range(3):
        env.reset(seed=seed)
        assert not env.is_success()


def test_full_suite_preset_has_224_images():
    cfg = make_config("full")
    assert cfg.third_person_size == (224, 224) and cfg.wrist_size == (224, 224)
    assert make_config("paper") == cfg and make_config("cpu") == make_config("small")  # old
    with pytest.raises(ValueError, match="unknown suite preset 'nope'; choose from small, full"):
        make_config("nope")
    with pytest.raises(ValueError):
        CoarseEnv(task="fly")


def test_no_tall_object_stands_where_the_hand_works():
    from mrest.envs.suites.coarse_tasks import HAND_BOTTOM, HAND_HALF, sample_episode

    rng = np.random.default_rng(0)
    for _ in range(40):
        ep = sample_episode(rng, "heldout-geometry", ("pick_place", "pick_up"))
        x0, y0, _ = ep.placements[0].pose
        fp = ep.target.footprint
        for p in ep.placements[1:]:
            r = p.obj.footprint.radius
            near = (abs(p.pose[0] - x0) < HAND_HALF[0] + abs(fp.grasp_x) + r
                    and abs(p.pose[1] - y0) < HAND_HALF[1] + r)
            assert not (near and p.obj.footprint.height > fp.grasp_z + HAND_BOTTOM - 0.005)
