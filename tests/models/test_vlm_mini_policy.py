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
