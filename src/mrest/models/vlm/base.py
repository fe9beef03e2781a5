"""The VLM backbone interface: a frozen pretrained vision-language model seen as tokens.

Every backend (``hf-clip``, ``mini``, later an object-level one) returns hierarchical image
tokens ``(B, L, N, D)`` from a few of its blocks and a text embedding ``(B, T)``. Anything
trainable that conditions those tokens on language (FiLM, projections) lives in the policy's
slow stage, not here, so the backbone's outputs depend only on the image and can be cached.
"""

from __future__ import annotations

import abc
import hashlib
from typing import Any

import torch


def weights_hash(module: torch.nn.Module) -> str:
    """SHA-256 (hex, 16 chars) over every parameter and buffer, in name order."""
    h = hashlib.sha256()
    for name, t in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(str(t.dtype).encode())
        h.update(t.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes()
                 if t.numel() else b"")
    return h.hexdigest()[:16]


class VLMBackbone(torch.nn.Module, abc.ABC):
    """Frozen pretrained vision-language backbone: hierarchical image tokens + text embedding."""

    name: str
    """Backend name, e.g. ``"hf-clip"``, ``"mini"``."""
    pretrained: bool
    """True when loaded from trained weights."""
    image_size: int
    """Square input resolution expected by :meth:`image_features`."""
    width: int
    """D, token width of :meth:`image_features`."""
    text_dim: int
    """T, width of :meth:`text_features`."""
    layers: tuple[int, ...]
    """Which blocks' outputs are returned (hierarchical), e.g. ``(5, 8, 11)``."""
    num_tokens: int
    """N tokens per layer (patches, plus CLS if kept)."""

    @abc.abstractmethod
    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) float in [0, 1] (resized inside if needed) -> (B, L, N, D)."""

    @abc.abstractmethod
    def text_features(self, texts: list[str]) -> torch.Tensor:
        """list of B strings -> (B, T)."""

    def patch_text_logits(self, features: torch.Tensor, text: torch.Tensor
                          ) -> torch.Tensor | None:
        """(B, L, N, D) image features, (B, T) text embeddings -> (B, N) zero-shot grounding
        logits (how well each token matches the text), or None when the backend has no
        patch-level image-text alignment (override)."""
        return None

    def config(self) -> dict[str, Any]:
        """JSON-able description of the architecture and where it came from (override)."""
        return {}

    def identity(self) -> dict[str, Any]:
        """JSON-able: name, config, weights hash; used as cache key and in checkpoints."""
        if getattr(self, "_identity_cache", None) is None:
            self._identity_cache = {
                "name": self.name,
                "pretrained": bool(self.pretrained),
                "image_size": int(self.image_size),
                "width": int(self.width),
                "text_dim": int(self.text_dim),
                "layers": [int(x) for x in self.layers],
                "num_tokens": int(self.num_tokens),
                "config": self.config(),
                "weights_sha256": weights_hash(self),
            }
        return dict(self._identity_cache)

    def freeze(self) -> VLMBackbone:
        """No gradients, eval mode; the frozen setting of the paper."""
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()
        return self
