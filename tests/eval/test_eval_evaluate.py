"""evaluate(): eval.json content, determinism, and serial == parallel workers."""

from __future__ import annotations

import json

import pytest
import torch
from reach_env import SUITE, TASKS, make_leftward_policy, make_policy

from mrest.eval.evaluate import evaluate
from mrest.eval.seeds import episode_seed

torch.set_num_threads(1)


def test_eval_json_has_the_documented_keys(tmp_path):
    res = evaluate(make_policy, SUITE, "train", episodes_per_task=2, workers=1, seed=3,
                   out_dir=tmp_path, progress=False)
    d = json.loads((tmp_path / "eval.json").read_text())
    for key in ("success_mean", "per_task", "episodes", "split", "suite", "checkpoint",
                "config", "config_sha256", "seed", "latency"):
        assert key in d, key
    assert d["suite"] == SUITE and d["split"] == "train" and d["seed"] == 3
    assert set(d["per_task"]) == set(TASKS)
    assert len(d["episodes"]) == 2 * len(TASKS)
    for ep in d["episodes"]:
        assert set(ep) >= {"task", "seed", "instruction", "success", "duration", "steps"}
        assert ep["seed"] == episode_seed(3, ep["task"], ep["index"])
        assert ep["steps"] == 30 and ep["duration"] == pytest.approx(0.4)
    assert d["success_mean"] == pytest.approx(res.success_mean)
    assert "# Evaluation" in (tmp_path / "eval.md").read_text()
    tl = json.loads((tmp_path / "timeline.json").read_text())
    assert tl[0]["stages"] == ["slow", "mid", "fast"] and len(tl[0]["action_tick_ns"]) == 30


def _outcomes(res):
    return [(e.task, e.index, e.seed, e.success, e.steps) for e in res.episodes]


def test_same_seed_same_numbers_other_seed_other_episodes():
    a = evaluate(make_policy, SUITE, "train", 2, seed=0, progress=False)
    b = evaluate(make_policy, SUITE, "train", 2, seed=0, progress=False)
    c = evaluate(make_policy, SUITE, "train", 2, seed=1, progress=False)
    assert _outcomes(a) == _outcomes(b)
    assert [e.seed for e in a.episodes] != [e.seed for e in c.episodes]


def test_results_depend_on_the_policy_and_are_not_trivial():
    a = evaluate(make_policy, SUITE, "train", 4, seed=0, progress=False)
    b = evaluate(make_leftward_policy, SUITE, "train", 4, seed=0, progress=False)
    assert 0.0 < a.success_mean < 1.0
    # moving left reaches a left goal unless it spawns far off the hand's line (scene-dependent)
    assert b.per_task["reach-left"]["success"] >= 0.75
    assert b.per_task["reach-right"]["success"] == 0.0
    assert [e.success for e in a.episodes] != [e.success for e in b.episodes]


@pytest.mark.slow
def test_parallel_workers_match_one_worker(tmp_path):
    serial = evaluate(make_policy, SUITE, "train", 3, workers=1, seed=5, progress=False)
    parallel = evaluate(make_policy, SUITE, "train", 3, workers=2, seed=5, progress=False,
                        out_dir=tmp_path)
    assert _outcomes(serial) == _outcomes(parallel)
    assert serial.per_task == parallel.per_task
    assert serial.success_mean == parallel.success_mean
    assert json.loads((tmp_path / "eval.json").read_text())["timing"]["workers"] == 2


def test_evaluation_draws_the_scene_as_the_training_data_recorded():
    from mrest.checkpoints.identity import document_task_config
    from mrest.eval.suite_io import make_env, recorded_env

    doc = {"suite": {"name": "coarse", "task_config": {
        "robot_visual": "hull", "low_poly": False, "split": "train", "episode_s": 8.0,
        "third_person_size": [224, 224], "wrist_size": [128, 128], "tasks": ["push"]}}}
    kwargs = recorded_env("coarse", document_task_config(doc))
    # every recorded setting comes back (a paper-preset dataset's 224 px cameras too); the
    # split and the task are evaluation's to choose
    env = make_env("coarse", "pick_up", "heldout-visual", kwargs)
    try:
        cfg = env.cfg
        assert (cfg.robot_visual, cfg.low_poly) == ("hull", False)
        assert cfg.third_person_size == (224, 224) and cfg.wrist_size == (128, 128)
        assert cfg.split == "heldout-visual" and cfg.tasks == ("pick_up",)
        assert env.stream_specs["third_person_rgb"].shape == (224, 224, 3)
    finally:
        env.close()
    assert recorded_env("coarse", document_task_config({})) == {}
    assert document_task_config({"suite": "coarse"}) == {}
