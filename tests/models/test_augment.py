"""Asymmetric augmentation: third-person gets crops only, wrist also pixel-level changes."""

from __future__ import annotations

import torch
from model_test_utils import tiny_policy_cfg, tiny_stages, tiny_streams

from mrest.configs import AugmentConfig
from mrest.data import augment as aug
from mrest.models.policy import MResTPolicy
from mrest.models.vlm import build_backbone


def test_grid_offsets_distinct_centre_first():
    for size in (32, 64, 96, 224):
        g = aug.CropGeometry.for_size(size)
        offs = g.grid_offsets(9)
        assert offs[0] == g.center and len(set(offs)) == 9
        assert all(0 <= y <= g.max_offset and 0 <= x <= g.max_offset for y, x in offs)
    g = aug.CropGeometry.for_size(224)
    assert (g.resized, g.pad) == (226, 8)


def test_crop_is_exact_subwindow():
    g = aug.CropGeometry.for_size(16)
    x = torch.rand(3, 3, 20, 20)
    canvas = aug.resize_pad(x, g)
    offs = torch.tensor([[0, 0], [1, 2], [g.max_offset, g.max_offset]])
    out = aug.crop(canvas, offs, 16)
    for i, (dy, dx) in enumerate(offs.tolist()):
        assert torch.equal(out[i], canvas[i, :, dy:dy + 16, dx:dx + 16])


def test_pixel_augment_changes_colours_and_grays():
    torch.manual_seed(0)
    x = torch.rand(64, 3, 8, 8)
    y = aug.pixel_augment(x, aug.JitterParams(p=1.0, grayscale_p=0.5))
    assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1
    gray = (y[:, 0] == y[:, 1]).all(dim=(1, 2)) & (y[:, 1] == y[:, 2]).all(dim=(1, 2))
    assert 10 < int(gray.sum()) < 54
    assert (y - x).abs().mean() > 0.02
    none = aug.pixel_augment(x, aug.JitterParams(p=0.0, grayscale_p=0.0))
    torch.testing.assert_close(none, x)


def test_a_zero_or_whole_turn_hue_shift_keeps_the_image():
    x = torch.rand(4, 3, 5, 5)
    for turn in (0.0, 0.5, -0.5):
        back = aug.shift_hue(aug.shift_hue(x, torch.full((4, 1, 1), turn)),
                             torch.full((4, 1, 1), -turn))
        torch.testing.assert_close(back, x, atol=1e-5, rtol=0)
    torch.testing.assert_close(aug.shift_hue(x, torch.zeros(4, 1, 1)), x, atol=1e-6, rtol=0)


def test_third_person_never_gets_pixel_level_changes(tiny_clip_dir):
    """In training mode, every third-person view fed to the VLM is an exact crop of the
    resized-padded frame at one of the fixed offsets, while wrist inputs are jittered."""
    torch.manual_seed(0)
    vlm = build_backbone("hf-clip", path=tiny_clip_dir)
    p = MResTPolicy(tiny_policy_cfg(), tiny_streams(), tiny_stages(), vlm,
                    augment=AugmentConfig(jitter_p=1.0, grayscale_p=0.5)).train()
    seen = []
    orig = p.backbone.image_features
    p.backbone.image_features = lambda x: (seen.append(x.clone()), orig(x))[1]
    imgs = torch.randint(0, 256, (16, 24, 24, 3), dtype=torch.uint8)
    from mrest.policy_api import StageInputs

    for _ in range(4):
        p.slow_forward(StageInputs(streams={"third_person_rgb": imgs[:, None]},
                                   instruction=["x"] * 16))
    canvas = aug.resize_pad(aug.to_float_nchw(imgs), p.tp_geom)
    s = p.tp_geom.size
    used = set()
    for batch in seen:
        for i in range(16):
            match = [o for o in p.tp_offsets
                     if torch.equal(batch[i], canvas[i, :, o[0]:o[0] + s, o[1]:o[1] + s])]
            assert match, "third-person view is not an exact fixed-offset crop"
            used.add(match[0])
    assert len(used) > 3  # and the offsets do vary
    # the wrist camera does get pixel-level changes
    w = p.wrist_input(imgs)
    wc = aug.resize_pad(aug.to_float_nchw(imgs), p.wrist_geom)
    ws = p.wrist_geom.size
    exact = 0
    for i in range(16):
        x = w[i] * 0.25 + 0.5
        exact += any(torch.allclose(x, wc[i, :, dy:dy + ws, dx:dx + ws], atol=1e-6)
                     for dy in range(p.wrist_geom.max_offset + 1)
                     for dx in range(p.wrist_geom.max_offset + 1))
    assert exact == 0
