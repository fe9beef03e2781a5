"""The image tower of ``mini``: a conv stem and a small pre-norm ViT, read top to bottom.

The stem turns a (B, 3, S, S) image into a (S/8 x S/8) grid of tokens (a conv stem trains far
better than linear patchify at this data scale); ``depth`` transformer blocks follow and the
outputs of the blocks named in ``layers`` are the hierarchical tokens the policy reads.
:class:`MiniHeads` holds what only contrastive pretraining uses: the pooled image embedding,
the per-patch embedding of the region term, and the projection of the frozen text features
into the joint space (the projected text embedding is also what ``text_features`` returns).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from mrest.models.vlm.mini_text import TEXT_DIM

# Per-channel statistics used to normalise [0, 1] images (computed on rendered scenes; exact
# values matter little, a fixed constant keeps the backbone's output a pure function of pixels).
IMAGE_MEAN = (0.48, 0.46, 0.43)
IMAGE_STD = (0.24, 0.23, 0.24)


@dataclass(frozen=True)
class MiniTowerConfig:
    """Architecture of the mini image tower and its contrastive heads."""

    image_size: int = 64
    """Square input size; other sizes are resized bilinearly inside ``image_features``."""
    width: int = 128
    """Token width D."""
    depth: int = 4
    """Number of transformer blocks."""
    heads: int = 4
    """Attention heads per block."""
    mlp_ratio: float = 2.0
    """Hidden width of each block's MLP as a multiple of ``width``."""
    layers: tuple[int, ...] = (1, 3)
    """0-based indices of the blocks whose outputs ``image_features`` returns."""
    embed_dim: int = 256
    """Width of the joint image-text space (and of ``text_features``)."""
    text_dim: int = TEXT_DIM
    """Width of the frozen text encoder's sentence embedding."""
    stem_channels: tuple[int, int] = (32, 64)
    """Channels of the first two stride-2 convolutions of the stem."""

    def __post_init__(self) -> None:
        if self.image_size % 8:
            raise ValueError(f"image_size must be a multiple of 8, got {self.image_size}")
        if self.width % self.heads:
            raise ValueError("width must be divisible by heads")
        if not self.layers or any(not 0 <= i < self.depth for i in self.layers):
            raise ValueError(f"layers {self.layers} must index blocks 0..{self.depth - 1}")
        object.__setattr__(self, "layers", tuple(int(i) for i in self.layers))
        object.__setattr__(self, "stem_channels", tuple(int(c) for c in self.stem_channels))

    @property
    def grid(self) -> int:
        """Tokens per side."""
        return self.image_size // 8

    @property
    def num_tokens(self) -> int:
        return self.grid * self.grid

    def to_json(self) -> dict:
        d = asdict(self)
        d["layers"] = list(self.layers)
        d["stem_channels"] = list(self.stem_channels)
        return d

    @classmethod
    def from_json(cls, d: dict) -> MiniTowerConfig:
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in known}
        return cls(**kw)


class Block(nn.Module):
    """Pre-norm transformer block (no dropout: the tower is deterministic when frozen)."""

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        hidden = int(width * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, D) -> (B, N, D)
        b, n, d = x.shape
        qkv = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)                      # each (B, H, N, D/H)
        attn = F.scaled_dot_product_attention(q, k, v)            # (B, H, N, D/H)
        x = x + self.proj(attn.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class MiniImageTower(nn.Module):
    """(B, 3, S, S) in [0, 1] -> list over blocks of (B, N, D) tokens, N = (S/8)^2."""

    def __init__(self, cfg: MiniTowerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c1, c2 = cfg.stem_channels
        self.stem = nn.Sequential(
            nn.Conv2d(3, c1, 3, stride=2, padding=1), nn.GroupNorm(8, c1), nn.GELU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.GroupNorm(8, c2), nn.GELU(),
            nn.Conv2d(c2, cfg.width, 3, stride=2, padding=1),
        )
        self.pos = nn.Parameter(torch.zeros(1, cfg.num_tokens, cfg.width))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.blocks = nn.ModuleList(Block(cfg.width, cfg.heads, cfg.mlp_ratio)
                                    for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.width)
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        s = self.cfg.image_size
        if images.shape[-2:] != (s, s):
            images = F.interpolate(images, size=(s, s), mode="bilinear", align_corners=False,
                                   antialias=True)
        x = self.stem((images - self.mean) / self.std)             # (B, D, S/8, S/8)
        x = x.flatten(2).transpose(1, 2) + self.pos                # (B, N, D)
        outs = []
        for block in self.blocks:
            x = block(x)
            outs.append(x)
        outs[-1] = self.norm(outs[-1])
        return outs


INITIAL_LOGIT_SCALE = 1 / 0.07
"""CLIP's initial inverse temperature, used for both contrastive terms."""


class MiniHeads(nn.Module):
    """Pretraining heads: pooled image embedding, patch embedding, text projection."""

    def __init__(self, cfg: MiniTowerConfig) -> None:
        super().__init__()
        self.image_proj = nn.Linear(cfg.width, cfg.embed_dim)
        self.patch_proj = nn.Linear(cfg.width, cfg.embed_dim)
        # Linear, not an MLP: it keeps more of MiniLM's geometry for unseen words (measured:
        # held-out retrieval 0.80 vs 0.77 with a 2-layer MLP on the same image features).
        self.text_proj = nn.Linear(cfg.text_dim, cfg.embed_dim)
        self.attn_pool_query = nn.Parameter(torch.zeros(cfg.width))
        # Shape (1,), not (): weights_hash views every tensor as bytes, which 0-d ones refuse.
        self.log_scale_image = nn.Parameter(torch.full((1,), math.log(INITIAL_LOGIT_SCALE)))
        self.log_scale_region = nn.Parameter(torch.full((1,), math.log(INITIAL_LOGIT_SCALE)))

    def image_embedding(self, last: torch.Tensor) -> torch.Tensor:
        """(B, N, D) final tokens -> (B, E) unit vectors (attention pooling + projection)."""
        w = torch.softmax(last @ self.attn_pool_query / math.sqrt(last.shape[-1]), dim=1)
        pooled = (w.unsqueeze(-1) * last).sum(1)                   # (B, D)
        return F.normalize(self.image_proj(pooled), dim=-1)

    def patch_embedding(self, last: torch.Tensor) -> torch.Tensor:
        """(B, N, D) final tokens -> (B, N, E) unit vectors."""
        return F.normalize(self.patch_proj(last), dim=-1)

    def text_embedding(self, text: torch.Tensor) -> torch.Tensor:
        """(B, 384) frozen sentence embeddings -> (B, E) unit vectors in the joint space."""
        return F.normalize(self.text_proj(text), dim=-1)
