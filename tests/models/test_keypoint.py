"""Target token: soft-argmax over the patch grid (CLS excluded) finds the scored patch."""

from __future__ import annotations

import torch

from mrest.models.keypoint import TargetToken, patch_grid


def test_patch_grid_layouts():
    lead, g = patch_grid(64)
    assert lead == 0 and g.shape == (64, 2)
    lead, g = patch_grid(50)          # CLIP ViT-B/32: CLS + 7x7
    assert lead == 1 and g.shape == (49, 2)
    assert g.min() > -1 and g.max() < 1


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
