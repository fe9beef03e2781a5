"""Contract: every stage chain a config can ask for trains, evaluates and runs through the same
code as the full chain (the paper's spatial and temporal ablations are configuration)."""

from __future__ import annotations

import json

import pytest

from mrest.cli import main

TINY = ["vlm.backend=mini", "train.epochs=1", "train.steps_per_epoch=2", "train.batch_size=16",
        "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1", "train.keypoint_scenes=0"]

CHAINS = {
    # name: (overrides, [(stage, rate, streams, upstream)] expected in the checkpoint)
    "full": ([], [("slow", 5.0, ["third_person_rgb"], []),
                  ("mid", 20.0, ["wrist_rgb"], ["slow"]),
                  ("fast", 75.0, ["force_torque", "proprio"], ["mid"])]),
    "no-wrist": (["stages.drop_streams=wrist_rgb"],
                 [("slow", 5.0, ["third_person_rgb"], []),
                  ("fast", 75.0, ["force_torque", "proprio"], ["slow"])]),
    "no-third-person": (["stages.drop_streams=third_person_rgb"],
                        [("mid", 20.0, ["wrist_rgb"], []),
                         ("fast", 75.0, ["force_torque", "proprio"], ["mid"])]),
    "no-force-torque": (["stages.drop_streams=force_torque"],
                        [("slow", 5.0, ["third_person_rgb"], []),
                         ("mid", 20.0, ["wrist_rgb"], ["slow"]),
                         ("fast", 75.0, ["proprio"], ["mid"])]),
    "single-rate-5hz": (["stages.single_rate_hz=5"],
                        [("slow", 5.0, ["third_person_rgb"], []),
                         ("mid", 5.0, ["wrist_rgb"], ["slow"]),
                         ("fast", 5.0, ["force_torque", "proprio"], ["mid"])]),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CHAINS))
def test_chain_trains_evaluates_and_runs(name, tmp_path, coarse_data):
    overrides, want = CHAINS[name]
    run = tmp_path / "run"
    sets = [a for o in TINY + overrides for a in ("--set", o)]
    assert main(["train", "--data", str(coarse_data), "--preset", "cpu", "--out", str(run),
                 "--quiet", *sets]) == 0
    doc = json.loads((run / "checkpoint" / "policy.json").read_text())
    got = [(s["name"], s["rate_hz"], s["streams"], s["upstream"]) for s in doc["stages"]]
    assert got == want
    assert doc["config"]["stages"]["drop_streams"] == [o.split("=")[1] for o in overrides
                                                       if "drop_streams" in o]

    ev = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(run), "--suite", "coarse", "--episodes-per-task",
                 "1", "--tasks", "pick_up", "--max-steps", "40", "--out", str(ev),
                 "--no-progress"]) == 0
    assert json.loads((ev / "eval.json").read_text())["episodes_total"] == 1

    rt = tmp_path / "rt"
    # a box shared with other jobs misses deadlines: this checks the chain, not the timing
    assert main(["run", "--checkpoint", str(run), "--robot", "sim", "--duration", "2",
                 "--max-misses", "100000", "--stale-periods", "1000",
                 "--stale-consumer-periods", "1000", "--out", str(rt)]) == 0
    metrics = json.loads((rt / "metrics.json").read_text())
    assert set(metrics["stages"]) == {w[0] for w in want}
    assert metrics["stage_chain"]["warnings"] == []
    for stage, rate, _, _ in want:
        assert metrics["stages"][stage]["target_hz"] == rate and \
            metrics["stages"][stage]["ticks"] >= 1


@pytest.mark.slow
def test_deploying_at_another_rate_warns_and_is_recorded(tmp_path, coarse_data, capsys):
    run = tmp_path / "run"
    sets = [a for o in TINY for a in ("--set", o)]
    assert main(["train", "--data", str(coarse_data), "--preset", "cpu", "--out", str(run),
                 "--quiet", *sets]) == 0
    rt = tmp_path / "rt"
    assert main(["run", "--checkpoint", str(run), "--robot", "sim", "--duration", "1",
                 "--rate", "mid=10", "--max-misses", "100000", "--stale-periods", "1000",
                 "--stale-consumer-periods", "1000", "--out", str(rt)]) == 0
    assert "stage 'mid' runs at 10 Hz but was trained at 20 Hz" in capsys.readouterr().err
    chain = json.loads((rt / "metrics.json").read_text())["stage_chain"]
    assert chain["rate_overrides_hz"] == {"mid": 10.0}
    assert [s["rate_hz"] for s in chain["trained"]] == [5.0, 20.0, 75.0]
    assert [s["rate_hz"] for s in chain["deployed"]] == [5.0, 10.0, 75.0]
    assert len(chain["warnings"]) == 1
