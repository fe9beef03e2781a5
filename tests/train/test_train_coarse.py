"""The issue's check: `mrest train` on a 3-episode MT-Coarse dataset with a tiny override."""

from __future__ import annotations

import json

import pytest
import torch

from mrest.cli import main


@pytest.mark.slow
def test_train_on_three_coarse_episodes(tmp_path, clip_dir, coarse_data):
    data = coarse_data
    out = tmp_path / "run"
    rc = main(["train", "--data", str(data), "--preset", "cpu", "--out", str(out), "--quiet",
               "--vlm-path", str(clip_dir), "--set", "vlm.backend=hf-clip",
               "--set", "train.epochs=1", "--set", "train.steps_per_epoch=3",
               "--set", "train.batch_size=16", "--set", "policy.wrist_widths=8,16",
               "--set", "policy.wrist_blocks=1,1", "--set", "train.keypoint_scenes=4"])
    assert rc == 0
    doc = json.loads((out / "checkpoint" / "policy.json").read_text())
    assert [s["streams"] for s in doc["stages"]] == [
        ["third_person_rgb"], ["wrist_rgb"], ["force_torque", "proprio"]]
    assert doc["normalizer"]["gripper_discrete"] is True  # the expert's gripper is +-1
    # weights are plain safetensors; the resume state loads with weights_only=True
    from safetensors.torch import load_file

    assert load_file(str(out / "checkpoint" / "policy.safetensors"))
    torch.load(out / "checkpoint" / "resume.pt", weights_only=True)
    from mrest.checkpoints.store import load_policy

    p = load_policy(out)
    assert p.normalizer.discrete_gripper == 3


@pytest.mark.slow
def test_keypoint_labels_of_coarse_episodes_match_the_scene(coarse_data):
    import numpy as np

    from mrest.data.store import Dataset
    from mrest.envs.suites import default_stages
    from mrest.train.data import TrainData

    ds = Dataset.open(coarse_data)
    td = TrainData(ds, default_stages("coarse"))
    b = td.make_batch(np.concatenate(td.groups).tolist())
    for e in td.episodes:
        meta = ds.episodes[e].meta
        assert 0 < meta["target_moved_ns"] < ds.episodes[e].duration_ns
    # every task has a named object; the goal exists except for pick_up
    assert b.keypoint_valid[:, 0].any() and not b.keypoint_valid[:, 0].all()
    assert b.wrist_offset_valid.any()
    # offsets shrink as the expert closes in on the object (the last valid ones are small)
    off = b.wrist_offset[b.wrist_offset_valid].norm(dim=-1)
    assert float(off.min()) < 0.02 < float(off.max())


@pytest.mark.slow
def test_training_with_keypoint_losses_saves_a_loadable_policy(tmp_path, coarse_data):
    from mrest.configs import apply_overrides, preset
    from mrest.train.loop import train

    cfg = apply_overrides(preset("cpu"), [
        "vlm.backend=mini", "train.epochs=1", "train.steps_per_epoch=3", "train.batch_size=32",
        "policy.target_token=true", "policy.goal_token=true", "policy.wrist_keypoint=true",
        "train.keypoint_loss_weight=1.0", "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1",
        "train.keypoint_scenes=4"])
    res = train(cfg, coarse_data, tmp_path / "run", quiet=True, progress=False)
    from mrest.checkpoints.store import load_policy

    p = load_policy(res.checkpoint)
    assert p.n_keypoints == 2 and p.wrist_offset is not None
    # the fitted keypoint centre lies on the table, not at the origin
    assert 0.3 < float(p.keypoint_head.centre[0, 0]) < 0.7
