"""A MResT policy trained with the frozen mini backbone keeps the backbone bit-identical."""

from __future__ import annotations

import numpy as np
import torch
from model_test_utils import tiny_augment, tiny_policy_cfg, tiny_stages, tiny_streams

from mrest.models.policy import MResTPolicy, TrainBatch
from mrest.models.vlm import build_backbone, weights_hash
from mrest.policy_api import StageInputs

INSTR = "put the crimson cube in the mug"


def _batch(bs=2, bm=3, bf=6) -> TrainBatch:
    g = torch.Generator().manual_seed(1)

    def img(n):
        return torch.randint(0, 256, (n, 1, 24, 24, 3), generator=g, dtype=torch.uint8)

    slow = StageInputs(streams={"third_person_rgb": img(bs)}, instruction=[INSTR] * bs)
    mid = StageInputs(streams={"wrist_rgb": img(bm)}, instruction=[INSTR] * bm,
                      upstream_missing={"slow": torch.tensor([False, True, False])})
    fast = StageInputs(streams={"force_torque": torch.randn(bf, 1, 6, generator=g),
                                "proprio": torch.randn(bf, 1, 4, generator=g)},
                       instruction=[INSTR] * bf,
                       upstream_missing={"mid": torch.zeros(bf, dtype=torch.bool)})
    action = torch.randn(bf, 4, generator=g)
    action[:, 3] = (action[:, 3] > 0).float() * 2 - 1
    return TrainBatch(slow=slow, mid=mid, fast=fast, mid_to_slow=torch.tensor([0, 0, 1]),
                      fast_to_mid=torch.tensor([0, 0, 1, 1, 2, 2]), action=action)


def test_policy_training_leaves_mini_bit_identical():
    torch.manual_seed(0)
    vlm = build_backbone("mini", pretrained=False, width=32, depth=2, heads=2, embed_dim=24,
                         stem_channels=(8, 16), image_size=32)
    before = weights_hash(vlm)
    p = MResTPolicy(tiny_policy_cfg(), tiny_streams(), tiny_stages(), vlm,
                    augment=tiny_augment(), finetune_vlm=False)
    batch = _batch()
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
