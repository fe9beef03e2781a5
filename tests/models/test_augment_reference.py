"""The optimised augmentation gives the values of the plain formulation: the crops bit for bit,
the colour jitter to float32 rounding (its hue shift is the HSV round trip in closed form)."""

from __future__ import annotations

import torch

from mrest.data import augment as aug


def _ref_crop(canvas: torch.Tensor, offsets: torch.Tensor, size: int) -> torch.Tensor:
    ar = torch.arange(size)
    rows = (offsets[:, 0:1] + ar)[:, None, :, None]
    cols = (offsets[:, 1:2] + ar)[:, None, None, :]
    b = torch.arange(canvas.shape[0])[:, None, None, None]
    c = torch.arange(canvas.shape[1])[None, :, None, None]
    return canvas[b, c, rows, cols]


def _ref_rgb_to_hsv(x: torch.Tensor) -> torch.Tensor:
    r, g, b = x.unbind(1)
    maxc, _ = x.max(1)
    minc, _ = x.min(1)
    delta = maxc - minc
    s = torch.where(maxc > 0, delta / maxc.clamp_min(1e-8), torch.zeros_like(maxc))
    dc = delta.clamp_min(1e-8)
    rc, gc, bc = (maxc - r) / dc, (maxc - g) / dc, (maxc - b) / dc
    h = torch.where(maxc == r, bc - gc, torch.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.where(delta > 0, (h / 6.0) % 1.0, torch.zeros_like(h))
    return torch.stack([h, s, maxc], dim=1)


def _ref_hsv_to_rgb(x: torch.Tensor) -> torch.Tensor:
    h, s, v = x.unbind(1)
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.long() % 6
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = torch.stack([torch.stack(c, 1) for c in
                         ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))], 0)
    return table.gather(0, i[None, :, None].expand(1, -1, 3, *i.shape[1:]))[0]


def _ref_pixel_augment(x: torch.Tensor, params: aug.JitterParams,
                       g: torch.Generator) -> torch.Tensor:
    n = x.shape[0]

    def factor(rng: tuple[float, float]) -> torch.Tensor:
        strength = aug._uniform(rng[0], rng[1], n, g)
        return 1.0 + strength * (2 * torch.rand(n, generator=g) - 1)

    on = (torch.rand(n, generator=g) < params.p).float().view(n, 1, 1, 1)
    bf, cf, sf = (factor(r).clamp_min(0).view(n, 1, 1, 1)
                  for r in (params.brightness, params.contrast, params.saturation))
    hue_s = aug._uniform(params.hue[0], params.hue[1], n, g)
    hf = (hue_s * (2 * torch.rand(n, generator=g) - 1)).view(n, 1, 1)
    gray_on = (torch.rand(n, generator=g) < params.grayscale_p).view(n, 1, 1, 1)
    y = (x * bf).clamp(0, 1)
    m = aug._gray(y).mean(dim=(2, 3), keepdim=True)
    y = ((y - m) * cf + m).clamp(0, 1)
    gy = aug._gray(y)
    y = ((y - gy) * sf + gy).clamp(0, 1)
    hsv = _ref_rgb_to_hsv(y)
    hsv = torch.stack([(hsv[:, 0] + hf) % 1.0, hsv[:, 1], hsv[:, 2]], 1)
    y = _ref_hsv_to_rgb(hsv).clamp(0, 1)
    y = on * y + (1 - on) * x
    return torch.where(gray_on, aug._gray(y).expand_as(y), y)


def _images(n: int) -> torch.Tensor:
    img = torch.randint(0, 256, (n, 20, 20, 3), dtype=torch.uint8,
                        generator=torch.Generator().manual_seed(0))
    img[0], img[1], img[2] = 0, 255, 128                  # black, white, gray: delta == 0
    img[3, ..., 1] = img[3, ..., 0]                        # ties between channels
    img[4, ..., 2] = img[4, ..., 1]
    return img


def test_wrist_augmentation_matches_the_plain_formulation():
    geom = aug.CropGeometry.for_size(16)
    params = aug.JitterParams(p=0.7, grayscale_p=0.3)
    for seed in range(6):
        got_g, ref_g = (torch.Generator().manual_seed(seed) for _ in range(2))
        x = aug.resize_pad(aug.to_float_nchw(_images(24)), geom)
        off = aug.random_offsets(24, geom, got_g)
        assert torch.equal(aug.random_offsets(24, geom, ref_g), off)
        crop = aug.crop(x, off, geom.size)
        assert torch.equal(crop, _ref_crop(x, off, geom.size)) and crop.is_contiguous()
        torch.testing.assert_close(aug.pixel_augment(crop, params, got_g),
                                   _ref_pixel_augment(crop, params, ref_g), atol=2e-6, rtol=0)


def test_hue_shift_is_the_plain_hsv_round_trip():
    x = aug.to_float_nchw(_images(8))
    shift = torch.tensor([0.0, 0.3, -0.3, 0.5, -0.5, 0.02, -0.02, 0.49]).view(8, 1, 1)
    hsv = _ref_rgb_to_hsv(x)
    hsv = torch.stack([(hsv[:, 0] + shift) % 1.0, hsv[:, 1], hsv[:, 2]], 1)
    want = _ref_hsv_to_rgb(hsv).clamp(0, 1)
    got = aug.shift_hue(x, shift)
    torch.testing.assert_close(got, want, atol=2e-6, rtol=0)
    # black, white and gray have no hue: unchanged exactly, whatever the shift
    assert torch.equal(got[:3], x[:3])
