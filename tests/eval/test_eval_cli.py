"""`mrest eval` on a real checkpoint from mrest.train: JSON, serial == parallel, latency, video."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import pytest
import reach_env  # noqa: F401  (registers the "synthetic" test suite)

from mrest.cli import main


def _run(ck, out, *extra):
    return main(["eval", "--checkpoint", str(ck), "--suite", "synthetic", "--split", "train",
                 "--episodes-per-task", "1", "--out", str(out), "--no-progress", *extra])


@pytest.mark.slow
def test_cli_serial_and_parallel_agree_on_a_trained_checkpoint(synthetic_checkpoint, tmp_path):
    assert _run(synthetic_checkpoint, tmp_path / "a", "--workers", "1", "--seed", "7") == 0
    assert _run(synthetic_checkpoint, tmp_path / "b", "--workers", "2", "--seed", "7") == 0
    a = json.loads((tmp_path / "a" / "eval.json").read_text())
    b = json.loads((tmp_path / "b" / "eval.json").read_text())
    assert a["episodes"] == b["episodes"] and a["per_task"] == b["per_task"]
    assert a["success_mean"] == b["success_mean"]
    ck = a["checkpoint"]
    assert ck["path"] == str(synthetic_checkpoint) and len(ck["weights_sha256"]) == 64
    assert ck["method"] == "mrest" and ck["train_seed"] == 0 and ck["suite"] == "synthetic"
    assert a["config_sha256"] == b["config_sha256"]
    assert set(a["per_task"]) == {"pick", "push", "stack"}


def test_cli_latency_setting_and_video(synthetic_checkpoint, tmp_path):
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"stages": {
        "slow": {"latency_ms": {"p50": 150.0, "p99": 180.0, "max": 200.0}},
        "mid": {"latency_ms": {"p50": 12.0, "p99": 20.0, "max": 30.0}},
        "fast": {"latency_ms": {"p50": 1.0, "p99": 2.0, "max": 3.0}}}}))
    out = tmp_path / "lat"
    assert _run(synthetic_checkpoint, out, "--latency-profile", str(metrics),
                "--latency-ms", "fast=0", "--video-episodes", "1", "--max-steps", "20") == 0
    d = json.loads((out / "eval.json").read_text())
    assert d["latency"] == {"source": "profile+configured", "profile": str(metrics),
                            "latency_ms": {"fast": 0.0, "mid": 12.0, "slow": 150.0}}
    assert all(e["steps"] == 20 for e in d["episodes"])
    # with 150 ms slow latency, no slow output exists before 150 ms: the timeline shows it
    tl = json.loads((out / "timeline.json").read_text())[0]
    assert tl["action_staleness_ns"]["third_person_rgb"][0] == -1
    (video,) = d["videos"]
    assert "episode0001_push_0" in video
    with imageio.get_reader(video) as r:
        assert r.count_frames() == 9  # 30 Hz camera samples over 20 ticks at 75 Hz: 0..0.2667 s


def test_cli_chunk_decay_is_recorded_and_refused_for_a_single_step_policy(
        tiny_chunked_run, tmp_path, synthetic_checkpoint, capsys):
    ck = tiny_chunked_run[0]
    for workers in ("1", "2"):
        out = tmp_path / f"k{workers}"
        assert _run(ck, out, "--chunk-decay", "-0.3", "--workers", workers,
                    "--max-steps", "10") == 0
        assert json.loads((out / "eval.json").read_text())["config"]["chunk_decay"] == -0.3
    for workers in ("1", "2"):  # from the built policy, and from the recorded config
        assert _run(synthetic_checkpoint, tmp_path / f"single{workers}", "--chunk-decay", "0.3",
                    "--workers", workers) != 0
        assert "one action per tick" in capsys.readouterr().err


def test_a_worker_blends_with_the_spec_s_chunk_decay(tiny_chunked_run):
    from mrest.eval import workers

    spec = workers.WorkerSpec("synthetic", "train", None, chunk_decay=-0.3)
    workers.init_worker(str(tiny_chunked_run[0]), spec)
    try:
        assert workers._State.policy.chunk_blend.decay == -0.3
    finally:
        workers.close_worker()
