"""The ``full`` suite preset (224 px cameras, the paper's images) and the ``paper`` training
preset (the paper's architecture) end to end at tiny scale: the suite record the collection
writes is what training, evaluation and the runtime rebuild the suite from."""

from __future__ import annotations

import json

import pytest

from mrest.cli import main


@pytest.mark.slow
def test_paper_presets_collect_train_evaluate_and_run(tmp_path):
    from mrest.models.vlm.tiny_clip import save_tiny_clip

    clip = save_tiny_clip(tmp_path / "clip", image_size=32, patch_size=8)
    data = tmp_path / "data"
    assert main(["collect", "--suite", "coarse", "--suite-preset", "full", "--episodes", "2",
                 "--out", str(data), "--no-progress"]) == 0
    suite = json.loads((data / "mrest_dataset.json").read_text())["suite"]
    assert suite["task_config"]["preset"] == "full"
    assert suite["task_config"]["third_person_size"] == [224, 224]

    run = tmp_path / "run"
    assert main(["train", "--data", str(data), "--preset", "paper", "--out", str(run),
                 "--quiet", "--vlm-path", str(clip), "--set", "vlm.backend=hf-clip",
                 "--set", "train.epochs=1", "--set", "train.steps_per_epoch=2",
                 "--set", "train.batch_size=8"]) == 0
    doc = json.loads((run / "checkpoint" / "policy.json").read_text())
    assert doc["config"]["preset"] == "paper"
    assert doc["config"]["policy"]["wrist_widths"] == [64, 128, 256, 512]   # ResNet-18
    assert {s["name"]: s["shape"] for s in doc["streams"]}["wrist_rgb"] == [224, 224, 3]

    ev = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(run), "--suite", "coarse", "--episodes-per-task",
                 "1", "--tasks", "pick_up", "--max-steps", "20", "--out", str(ev),
                 "--no-progress"]) == 0
    result = json.loads((ev / "eval.json").read_text())
    assert result["episodes_total"] == 1
    # evaluation rebuilt the suite from the training data's record, 224 px cameras and all
    assert result["config"]["env_kwargs"]["task_config"]["third_person_size"] == [224, 224]

    # the ResNet-18 at 224 px misses 20 Hz deadlines, and 224 px rendering delays sensor
    # samples, on a shared CPU: this checks the wiring, not the timing
    rt = tmp_path / "rt"
    assert main(["run", "--checkpoint", str(run), "--robot", "sim", "--duration", "2",
                 "--max-misses", "100000", "--stale-periods", "1000",
                 "--stale-consumer-periods", "1000", "--out", str(rt)]) == 0
    metrics = json.loads((rt / "metrics.json").read_text())
    assert metrics["stages"]["fast"]["ticks"] >= 1
