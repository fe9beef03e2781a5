"""The contrastive objectives of mini pretraining."""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from mrest.pretrain import losses


def test_infonce_rewards_matching_pairs():
    x = F.normalize(torch.randn(8, 16), dim=-1)
    scale = torch.tensor(10.0)
    matched = losses.image_text_infonce(x, x, scale)
    shuffled = losses.image_text_infonce(x, x.roll(1, 0), scale)
    assert matched < 0.5 * shuffled
    same = losses.image_text_infonce(x[:1].expand(8, -1), x[:1].expand(8, -1), scale)
    assert math.isclose(same.item(), math.log(8), rel_tol=1e-5)


def test_grounding_prefers_the_covered_patches():
    patches = F.normalize(torch.randn(2, 9, 16), dim=-1)
    txt = patches[torch.tensor([0, 1]), torch.tensor([4, 7])]       # captions = patch 4 / 7
    cov = torch.zeros(2, 9)
    cov[0, 4] = cov[1, 7] = 1.0
    idx = torch.tensor([0, 1])
    right = losses.grounding_loss(patches, txt, cov, idx, torch.tensor(20.0))
    wrong = losses.grounding_loss(patches, txt, cov.roll(1, -1), idx, torch.tensor(20.0))
    assert right < wrong


def test_object_contrast_treats_identical_captions_as_positives():
    obj = F.normalize(torch.randn(4, 8), dim=-1)
    txt = obj.clone()
    ids = torch.tensor([0, 1, 2, 3])
    dup = torch.tensor([0, 0, 2, 3])                                 # objects 0, 1 same caption
    txt_dup = txt.clone()
    txt_dup[1] = txt_dup[0]
    a = losses.object_text_infonce(obj, txt, ids, torch.tensor(10.0))
    b = losses.object_text_infonce(obj, txt_dup, dup, torch.tensor(10.0))
    assert torch.isfinite(a) and torch.isfinite(b)
    emb = losses.object_embeddings(obj[None].expand(1, 4, 8), torch.eye(4), torch.zeros(4).long())
    torch.testing.assert_close(emb, obj)
