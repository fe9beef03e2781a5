"""A MResT policy trained with the frozen mini backbone keeps the backbone bit-identical."""

from __future__ import annotations

import numpy as np
import torch
from model_test_utils import (
    random_train_batch,
    tiny_augment,
    tiny_policy_cfg,
    tiny_stages,
    tiny_streams,
)

from mrest.models.policy import MResTPolicy
from mrest.models.vlm import build_backbone, weights_hash

INSTR = "put the crimson cube in the mug"


def test_policy_training_leaves_mini_bit_identical():
    torch.manual_seed(0)
    vlm = build_backbone("mini", pretrained=False, width=32, depth=2, heads=2, embed_dim=24,
                         stem_channels=(8, 16), image_size=32)
    before = weights_hash(vlm)
    p = MResTPolicy(tiny_policy_cfg(), tiny_streams(), tiny_stages(), vlm,
                    augment=tiny_augment(), finetune_vlm=False)
    batch = random_train_batch(INSTR)
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 4),
                      "action": batch.action.numpy()}, action="action")
    head_before = p.head.mlp[0].weight.clone()
    opt = torch.optim.AdamW(p.parameters(), lr=1e-2, weight_decay=0.1)  # every parameter
    p.train()
    for _ in range(3):
        loss, _ = p(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert torch.isfinite(loss)
    assert not torch.equal(head_before, p.head.mlp[0].weight)
    assert weights_hash(p.backbone) == before


def _tiny_mini(layers=None):
    return build_backbone("mini", pretrained=False, width=32, depth=2, heads=2, embed_dim=24,
                          stem_channels=(8, 16), image_size=32, layers=layers)


def test_mini_grounding_logits_need_the_final_block():
    torch.manual_seed(0)
    vlm = _tiny_mini(layers=(0, 1)).eval()
    feats = vlm.image_features(torch.rand(2, 3, 32, 32))             # (2, L, 16, 32)
    text = vlm.text_features(["the red block", "the blue mug"])
    logits = vlm.patch_text_logits(feats, text)
    assert logits.shape == (2, vlm.num_tokens)
    patches = vlm.patch_embedding(torch.rand(1, 3, 32, 32))
    assert patches.shape[1] == vlm.num_tokens
    assert _tiny_mini(layers=(0,)).patch_text_logits(feats[:, :1], text) is None


def test_keypoint_loss_trains_the_target_and_goal_queries():
    from dataclasses import replace

    torch.manual_seed(0)
    cfg = replace(tiny_policy_cfg(), target_token=True, goal_token=True, wrist_keypoint=True)
    p = MResTPolicy(cfg, tiny_streams(), tiny_stages(), _tiny_mini(layers=(0, 1)),
                    augment=tiny_augment(), finetune_vlm=False)
    batch = random_train_batch(INSTR)
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 4),
                      "action": batch.action.numpy()}, action="action")
    batch.keypoints = torch.tensor([[[0.5, 0.1], [0.45, 0.2]], [[0.6, -0.1], [0.0, 0.0]]])
    batch.keypoint_valid = torch.tensor([[True, True], [False, False]])
    batch.wrist_offset = torch.tensor([[0.02, -0.01], [0.0, 0.0], [0.5, 0.5]])
    batch.wrist_offset_valid = torch.tensor([True, False, False])
    p.keypoint_loss_weight = 1.0
    p.train()
    loss, info = p(batch)
    assert "loss_keypoint" in info and info["loss"] > info["loss_keypoint"] > 0
    assert info["loss_wrist_offset"] > 0
    loss.backward()
    assert p.target.score.weight.grad.abs().sum() > 0
    assert p.wrist_offset.weight.grad.abs().sum() > 0
    assert all(lin.weight.grad.abs().sum() > 0 for lin in p.keypoint_head.proj)
    p.zero_grad()
    p.keypoint_loss_weight = 0.0
    _, info = p(batch)
    assert "loss_keypoint" not in info and "loss_wrist_offset" not in info
    mid, slow = batch.inputs["mid"], batch.inputs["slow"]
    assert p.mid_forward(mid, p.slow_forward(slow)[batch.rows["mid"]],
                         None).shape[1] == 4                         # 2 CLS + target + goal


def test_goal_token_alone_is_rejected():
    from dataclasses import replace

    import pytest

    with pytest.raises(ValueError, match="goal_token needs policy.target_token"):
        MResTPolicy(replace(tiny_policy_cfg(), goal_token=True), tiny_streams(), tiny_stages(),
                    _tiny_mini(), augment=tiny_augment(), finetune_vlm=False)
