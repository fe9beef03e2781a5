"""Keypoint tokens: soft-argmax over the patch grid, the grounding prior, the auxiliary head."""

from __future__ import annotations

import torch

from mrest.models.keypoint import (
    KeypointHead,
    TargetToken,
    patch_grid,
    pool_patches,
    pooled_token_count,
)


def test_patch_grid_layouts():
    lead, g = patch_grid(64)
    assert lead == 0 and g.shape == (64, 2)
    lead, g = patch_grid(50)          # CLIP ViT-B/32: CLS + 7x7
    assert lead == 1 and g.shape == (49, 2)
    assert g.min() > -1 and g.max() < 1


def test_pool_patches_averages_grid_blocks_and_keeps_the_cls_token():
    tok = torch.arange(64 * 2, dtype=torch.float32).reshape(1, 64, 2)   # 8x8, no CLS
    out = pool_patches(tok, 2)
    assert out.shape == (1, 16, 2) == (1, pooled_token_count(64, 2), 2)
    # output (row 1, col 2) is the mean of input rows 2-3, cols 4-5
    want = tok[0, [2 * 8 + 4, 2 * 8 + 5, 3 * 8 + 4, 3 * 8 + 5]].mean(0)
    torch.testing.assert_close(out[0, 1 * 4 + 2], want)
    clip = torch.randn(3, 50, 4)                 # CLIP ViT-B/32: CLS + 7x7 -> CLS + 4x4
    out = pool_patches(clip, 2)
    assert out.shape == (3, 17, 4) == (3, pooled_token_count(50, 2), 4)
    assert torch.equal(out[:, 0], clip[:, 0])
    # the last, narrower column averages only the patches that exist
    torch.testing.assert_close(out[:, 1 + 3], clip[:, 1 + torch.tensor([6, 13])].mean(1))
    assert torch.equal(pool_patches(clip, 1), clip) and pooled_token_count(50, 1) == 50


def test_soft_argmax_points_at_the_scored_patch():
    tt = TargetToken(17, 8)           # CLS + 4x4
    with torch.no_grad():
        tt.score.weight.zero_()
        tt.score.weight[0, 0] = 50.0
        tt.score.bias.zero_()
    tok = torch.zeros(1, 17, 8)
    tok[0, 1 + 6, 0] = 1.0            # patch row 1, col 2 -> x = 0.25, y = -0.25
    attn = tt.score(tok[:, 1:]).squeeze(-1).softmax(-1)
    xy = attn @ tt.grid
    torch.testing.assert_close(xy, torch.tensor([[0.25, -0.25]]), atol=1e-3, rtol=0)
    assert tt(tok).shape == (1, 1, 8)


def test_grounding_prior_steers_only_the_target_query():
    tt = TargetToken(16, 8, queries=2)  # 4x4, no CLS
    with torch.no_grad():
        tt.score.weight.zero_()
        tt.score.bias.zero_()
    prior = torch.zeros(1, 16)
    prior[0, 5] = 40.0                  # row 1, col 1 -> x = y = -0.25
    attn = tt.attention(torch.randn(1, 16, 8), prior)
    assert attn.shape == (1, 2, 16)
    assert attn[0, 0, 5] > 0.99
    torch.testing.assert_close(attn[0, 1], torch.full((16,), 1 / 16))
    assert tt(torch.randn(3, 16, 8), prior.expand(3, -1)).shape == (3, 2, 8)


def test_keypoint_head_centre_and_masked_loss():
    head = KeypointHead(8, queries=2, scale_m=0.1)
    labels = torch.tensor([[[0.5, 0.1], [0.4, 0.2]], [[0.7, -0.1], [9.0, 9.0]]])
    valid = torch.tensor([[True, True], [True, False]])
    head.fit_centre(labels, valid)
    torch.testing.assert_close(head.centre, torch.tensor([[0.6, 0.0], [0.4, 0.2]]))
    with torch.no_grad():
        for p in head.proj:
            p.weight.zero_()
            p.bias.zero_()
    tokens = torch.zeros(2, 2, 8)
    # predictions = centre: each valid target row is 0.1 m off in x and in y (2 units), the
    # valid goal is exact, and the invalid goal label (9, 9) must not count
    loss = head.loss(tokens, labels, valid)
    torch.testing.assert_close(loss, torch.tensor((2.0 + 2.0 + 0.0) / 3))
