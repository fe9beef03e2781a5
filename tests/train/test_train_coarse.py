"""The issue's check: `mrest train` on a 3-episode MT-Coarse dataset with a tiny override."""

from __future__ import annotations

import json

import pytest
import torch

from mrest.cli import main


@pytest.mark.slow
def test_train_on_three_coarse_episodes(tmp_path, clip_dir):
    from mrest.data.collect import CollectConfig, collect

    data = tmp_path / "coarse"
    collect(CollectConfig(suite="coarse", episodes=3, out=str(data)), progress=False)
    out = tmp_path / "run"
    rc = main(["train", "--data", str(data), "--preset", "cpu", "--out", str(out), "--quiet",
               "--vlm-path", str(clip_dir), "--set", "vlm.backend=hf-clip",
               "--set", "train.epochs=1", "--set", "train.steps_per_epoch=3",
               "--set", "train.batch_size=16", "--set", "policy.wrist_widths=8,16",
               "--set", "policy.wrist_blocks=1,1"])
    assert rc == 0
    doc = json.loads((out / "checkpoint" / "policy.json").read_text())
    assert [s["streams"] for s in doc["stages"]] == [
        ["third_person_rgb"], ["wrist_rgb"], ["force_torque", "proprio"]]
    assert doc["normalizer"]["gripper_discrete"] is True  # the expert's gripper is +-1
    # weights are plain safetensors; the resume state loads with weights_only=True
    from safetensors.torch import load_file

    assert load_file(str(out / "checkpoint" / "policy.safetensors"))
    torch.load(out / "checkpoint" / "resume.pt", weights_only=True)
    from mrest.train.checkpoint import load_policy

    p = load_policy(out)
    assert p.normalizer.discrete_gripper == 3
