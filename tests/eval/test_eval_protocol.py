"""The paper's protocol during training: evaluate every N epochs, report mean of the k best."""

from __future__ import annotations

import json

import pytest
import torch
from reach_env import SUITE, make_policy

from mrest.eval.protocol import TrainingEvalConfig, TrainingEvalProtocol


def test_evaluates_every_n_epochs_and_summarises_the_best_k(tmp_path):
    cfg = TrainingEvalConfig(every_epochs=2, episodes_per_task=4, best_k=2)
    protocol = TrainingEvalProtocol(SUITE, cfg, out_dir=tmp_path)
    policy = make_policy().train()
    ran = []
    for epoch in range(1, 6):
        with torch.no_grad():  # stands in for an epoch of training: the policy changes
            policy.fast_net[-1].bias[0] = -0.5 * epoch
        ev = protocol.maybe_evaluate(epoch, policy, final=epoch == 5)
        ran.append(ev is not None)
        assert policy.training  # restored after the rollouts
    assert ran == [False, True, False, True, True]
    s = protocol.summary()
    values = [e["success_mean"] for e in s["evaluations"]]
    assert [e["epoch"] for e in s["evaluations"]] == [2, 4, 5]
    assert len(set(values)) > 1  # the policy changed, so did its success
    assert s["best_k_mean"] == pytest.approx(sum(sorted(values)[-2:]) / 2)
    assert sorted(s["best_epochs"]) == sorted(
        e["epoch"] for e in sorted(s["evaluations"], key=lambda e: -e["success_mean"])[:2])
    on_disk = json.loads((tmp_path / "protocol.json").read_text())
    assert on_disk["best_k_mean"] == s["best_k_mean"]
    resumed = TrainingEvalProtocol(SUITE, cfg, out_dir=tmp_path)  # e.g. training resumed
    assert resumed.summary()["evaluations"] == s["evaluations"]
    assert resumed.maybe_evaluate(4, policy) is None  # epoch 4 was evaluated already
    tagged = json.loads((tmp_path / "epoch004" / "eval.json").read_text())
    assert tagged["tags"] == {"protocol_epoch": 4} and tagged["split"] == "train"


def test_defaults_follow_the_paper():
    cfg = TrainingEvalConfig()
    assert (cfg.every_epochs, cfg.episodes_per_task, cfg.best_k, cfg.split) == (4, 20, 5,
                                                                                 "train")
    protocol = TrainingEvalProtocol(SUITE)
    assert [e for e in range(1, 13) if protocol.due(e)] == [4, 8, 12]
    assert protocol.summary()["best_k_mean"] is None


def test_train_cli_runs_the_protocol_after_epochs(tmp_path):
    """`mrest train --eval-every 1` evaluates the live policy after each epoch during training."""
    import json

    from mrest.cli import main
    from mrest.data.synthetic import write_synthetic_dataset
    from mrest.models.vlm.tiny_clip import save_tiny_clip

    clip = save_tiny_clip(tmp_path / "clip", image_size=32, patch_size=8)
    data = write_synthetic_dataset(tmp_path / "data", episodes=2, seconds=0.5, image_hw=(32, 32))
    out = tmp_path / "run"
    tiny = ["vlm.backend=hf-clip", f"vlm.path={clip}", "train.epochs=2",
            "train.steps_per_epoch=1", "train.batch_size=8", "policy.image_size=32",
            "policy.wrist_image_size=32", "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1",
            "policy.wrist_stem_pool=false", "policy.width=32", "policy.heads=4",
            "policy.ff_dim=64", "policy.fusion_layers=1", "policy.head_hidden=32"]
    args = ["train", "--data", str(data), "--out", str(out), "--quiet", "--eval-every", "1",
            "--eval-episodes", "1", "--eval-best-k", "1"]
    for o in tiny:
        args += ["--set", o]
    assert main(args) == 0
    summary = json.loads((out / "protocol" / "protocol.json").read_text())
    assert [e["epoch"] for e in summary["evaluations"]] == [1, 2]
    assert summary["best_k"] == 1 and summary["best_k_mean"] is not None
