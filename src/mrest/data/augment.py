"""Asymmetric image augmentation, in torch, on batches.

Both cameras are resized slightly larger, replicate-padded and randomly cropped back to size
(the paper: 226 then shift 8 at 224 px; the same ratios at other resolutions). Only the wrist
camera also gets pixel-level changes (colour jitter, stochastic grayscale): the third-person
view feeds a frozen VLM whose features are cached for a fixed set of crop offsets, and it must
keep the colours the instruction refers to.

Written here rather than with ``torchvision.transforms.v2``: torchvision is no dependency (its
PyPI wheels pin a torch build, a CUDA one on Linux), and the third-person crop must be one of the
fixed offsets whose VLM features are cached, which a generic random crop does not draw from.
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
    """canvas (B, 3, H', W'); offsets (B, 2) long (dy, dx) -> (B, 3, size, size) contiguous."""
    if canvas.shape[0] == 0:
        return canvas.new_zeros((0, canvas.shape[1], size, size))
    # one slice per image, copied once by the stack (advanced indexing over (B, C, S, S)
    # index grids cost ~10x more on CPU)
    return torch.stack([canvas[i, :, dy:dy + size, dx:dx + size]
                        for i, (dy, dx) in enumerate(offsets.tolist())])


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


# per output channel (R, G, B): n in HSV -> RGB's closed form, c = V - V S clamp(min(k, 4 - k))
# with k = (n + hue in sixths) mod 6
_CHANNEL_N = torch.tensor([5.0, 3.0, 1.0]).view(1, 3, 1, 1)


def shift_hue(x: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1], (B, 1, 1) hue shift in turns (|shift| <= 0.5) -> the same
    image with its HSV hue rotated by ``shift``, saturation and value kept.

    The HSV round trip in closed form: RGB's max is V and max - min is V S, so no saturation
    plane, sector table or gather is needed (about 1.5x fewer passes over the batch than
    converting to HSV planes and back; equal to that to ~1e-6, tests/models)."""
    r, g, b = x.unbind(1)
    maxc = x.amax(1)  # amax/amin: the values of max/min without their ~30x slower indices
    delta = maxc - x.amin(1)                                          # V S, (B, H, W)
    r_max, g_max = maxc == r, maxc == g
    num = torch.where(r_max, g - b, torch.where(g_max, b - r, r - g))
    # hue in sixths, offset by +6 in the red sector so that it stays > -1 before the shift;
    # where delta == 0 the numerator is 0, and every channel comes out as V
    sector = torch.where(r_max, 6.0, torch.where(g_max, 2.0, 4.0))
    h6 = num / delta.clamp_min(1e-8) + sector + 6.0 * shift           # (B, H, W)
    k = (h6[:, None] + _CHANNEL_N.to(x.device)).remainder_(6.0)       # (B, 3, H, W)
    return maxc[:, None] - delta[:, None] * torch.minimum(k, 4.0 - k).clamp_(0.0, 1.0)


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

    # in-place steps on fresh tensors and per-image selection instead of whole-batch blends:
    # the same values, with fewer passes over the batch (these ops are memory-bound)
    y = (x * bf).clamp_(0, 1)
    m = _gray(y).mean(dim=(2, 3), keepdim=True)
    y = (y - m).mul_(cf).add_(m).clamp_(0, 1)
    gy = _gray(y)
    y = (y - gy).mul_(sf).add_(gy).clamp_(0, 1)
    if params.hue[1] > 0:
        y = shift_hue(y, hf)
    off = (on.view(n) == 0).nonzero().view(-1)
    y[off] = x[off]                          # images drawn not to be jittered
    gray = gray_on.view(n).nonzero().view(-1)
    y[gray] = _gray(y[gray]).expand(-1, 3, -1, -1)
    return y
