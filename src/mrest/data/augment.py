"""Asymmetric image augmentation, in torch, on batches.

Both cameras are resized slightly larger, replicate-padded and randomly cropped back to size
(the paper: 226 then shift 8 at 224 px; the same ratios at other resolutions). Only the wrist
camera also gets pixel-level changes (colour jitter, stochastic grayscale): the third-person
view feeds a frozen VLM whose features are cached for a fixed set of crop offsets, and it must
keep the colours the instruction refers to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class CropGeometry:
    """Resize-pad-crop geometry for one output size."""

    size: int
    """Output side S."""
    resized: int
    """Side R the image is first resized to (R >= S)."""
    pad: int
    """Replicate padding on each side before cropping."""

    @classmethod
    def for_size(cls, size: int, resize_ratio: float = 226 / 224,
                 shift_ratio: float = 8 / 224) -> CropGeometry:
        resized = max(size, round(size * resize_ratio))
        pad = max(1, round(size * shift_ratio)) if shift_ratio > 0 else 0
        return cls(size=size, resized=resized, pad=pad)

    @property
    def max_offset(self) -> int:
        """Crop offsets run over ``0..max_offset`` on each axis."""
        return self.resized + 2 * self.pad - self.size

    @property
    def center(self) -> tuple[int, int]:
        c = self.max_offset // 2
        return c, c

    def grid_offsets(self, count: int) -> list[tuple[int, int]]:
        """``count`` fixed, distinct (dy, dx) offsets on an even grid; the centre first."""
        side = max(1, math.ceil(math.sqrt(count)))
        while True:
            vals = sorted({round(i * self.max_offset / max(1, side - 1)) for i in range(side)})
            grid = [(y, x) for y in vals for x in vals if (y, x) != self.center]
            if len(grid) + 1 >= count or len(vals) == self.max_offset + 1:
                # corners first, then edges: small subsets stay symmetric about the centre
                ends = (0, self.max_offset)
                grid.sort(key=lambda o: -((o[0] in ends) + (o[1] in ends)))
                return ([self.center] + grid)[:count]
            side += 1


def to_float_nchw(images: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float in [0, 1]."""
    return images.permute(0, 3, 1, 2).float().div_(255.0)


def resize_pad(images: torch.Tensor, geom: CropGeometry) -> torch.Tensor:
    """(B, 3, H, W) float -> (B, 3, R + 2P, R + 2P): the canvas every crop is cut from."""
    x = images
    if x.shape[-2:] != (geom.resized, geom.resized):
        x = F.interpolate(x, size=(geom.resized, geom.resized), mode="bilinear",
                          align_corners=False, antialias=True)
    if geom.pad:
        x = F.pad(x, (geom.pad,) * 4, mode="replicate")
    return x


def crop(canvas: torch.Tensor, offsets: torch.Tensor, size: int) -> torch.Tensor:
    """canvas (B, 3, H', W'); offsets (B, 2) long (dy, dx) -> (B, 3, size, size)."""
    bsz = canvas.shape[0]
    ar = torch.arange(size, device=canvas.device)
    rows = (offsets[:, 0:1] + ar)[:, None, :, None]           # (B, 1, S, 1)
    cols = (offsets[:, 1:2] + ar)[:, None, None, :]           # (B, 1, 1, S)
    b = torch.arange(bsz, device=canvas.device)[:, None, None, None]
    c = torch.arange(canvas.shape[1], device=canvas.device)[None, :, None, None]
    return canvas[b, c, rows, cols]


def view(images: torch.Tensor, geom: CropGeometry, offsets: torch.Tensor | None = None
         ) -> torch.Tensor:
    """Geometric view: (B, 3, H, W) float -> (B, 3, S, S); ``offsets=None`` is the centre."""
    canvas = resize_pad(images, geom)
    if offsets is None:
        offsets = torch.tensor([geom.center], device=images.device).expand(images.shape[0], 2)
    return crop(canvas, offsets.to(images.device), geom.size)


def random_offsets(batch: int, geom: CropGeometry, generator: torch.Generator | None = None
                   ) -> torch.Tensor:
    """(B, 2) uniform crop offsets over the full range."""
    return torch.randint(0, geom.max_offset + 1, (batch, 2), generator=generator)


# --- pixel-level (wrist only) -------------------------------------------------------------

def _gray(x: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) -> (B, 1, H, W) luma."""
    return (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])


def _rgb_to_hsv(x: torch.Tensor) -> torch.Tensor:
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


def _hsv_to_rgb(x: torch.Tensor) -> torch.Tensor:
    h, s, v = x.unbind(1)
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.long() % 6
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = torch.stack([torch.stack(c, 1) for c in
                         ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))], 0)
    idx = i[None, :, None].expand(1, -1, 3, *i.shape[1:])
    return table.gather(0, idx)[0]


def _uniform(lo: float, hi: float, n: int, g: torch.Generator | None) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g)


@dataclass(frozen=True)
class JitterParams:
    """Colour jitter strength ranges (a strength is drawn per image, then a factor from it)."""

    p: float = 0.8
    """Probability that an image is jittered at all."""
    brightness: tuple[float, float] = (0.4, 0.8)
    contrast: tuple[float, float] = (0.4, 0.8)
    saturation: tuple[float, float] = (0.4, 0.6)
    hue: tuple[float, float] = (0.0, 0.5)
    grayscale_p: float = 0.2
    """Probability that an image is turned to grayscale."""


def pixel_augment(x: torch.Tensor, params: JitterParams,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, 3, H, W) in [0, 1] -> jittered and/or grayscaled copy, per image at random."""
    n = x.shape[0]
    g = generator

    def factor(rng: tuple[float, float]) -> torch.Tensor:
        strength = _uniform(rng[0], rng[1], n, g)
        return 1.0 + strength * (2 * torch.rand(n, generator=g) - 1)  # U(1-s, 1+s)

    on = (torch.rand(n, generator=g) < params.p).float().view(n, 1, 1, 1).to(x.device)
    bf, cf, sf = (factor(r).clamp_min(0).view(n, 1, 1, 1).to(x.device)
                  for r in (params.brightness, params.contrast, params.saturation))
    hue_s = _uniform(params.hue[0], params.hue[1], n, g)
    hf = (hue_s * (2 * torch.rand(n, generator=g) - 1)).view(n, 1, 1).to(x.device)
    gray_on = (torch.rand(n, generator=g) < params.grayscale_p).view(n, 1, 1, 1).to(x.device)

    y = (x * bf).clamp(0, 1)
    m = _gray(y).mean(dim=(2, 3), keepdim=True)
    y = ((y - m) * cf + m).clamp(0, 1)
    gy = _gray(y)
    y = ((y - gy) * sf + gy).clamp(0, 1)
    if params.hue[1] > 0:
        hsv = _rgb_to_hsv(y)
        hsv = torch.stack([(hsv[:, 0] + hf) % 1.0, hsv[:, 1], hsv[:, 2]], 1)
        y = _hsv_to_rgb(hsv).clamp(0, 1)
    y = on * y + (1 - on) * x
    return torch.where(gray_on, _gray(y).expand_as(y), y)
