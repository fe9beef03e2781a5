"""``mini``: the project's own compact pretrained VLM, the offline default backend.

A small conv-stem ViT image tower, pretrained contrastively (``mrest pretrain-vlm``) on rendered
table-top scenes against the frozen pretrained MiniLM sentence encoder (locked-text tuning).
``image_features`` returns tokens of the blocks in ``layers``; ``text_features`` returns the
caption embedding projected into the joint image-text space (what CLIP's ``text_embeds`` is).

Weights are safetensors + a JSON config in one directory.
:func:`mrest.pretrain.default_build.ensure_mini_backbone` finds the default build -- shipped
inside the package, else cached under ``$MREST_CACHE`` (default ``~/.cache/mrest``) -- and
pretrains it there once if neither exists; ``build_backbone("mini")`` without a path uses it.

>>> vlm = build_backbone("mini")                           # doctest: +SKIP
>>> vlm.image_features(torch.rand(2, 3, 64, 64)).shape     # doctest: +SKIP
torch.Size([2, 2, 64, 128])
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch.nn import functional as F

from mrest.models.vlm.base import VLMBackbone
from mrest.models.vlm.mini_text import MiniLMTextEncoder, minilm_identity
from mrest.models.vlm.mini_tower import MiniHeads, MiniImageTower, MiniTowerConfig

WEIGHTS_FILE = "weights.safetensors"
CONFIG_FILE = "config.json"
FORMAT = "mrest-mini-vlm"
FORMAT_VERSION = 1
PACKAGED_DIR = Path(__file__).parent / "weights" / "mini-default"
"""Where a default build shipped inside the package lives (if it was shipped)."""

_TEXT_ENCODER: MiniLMTextEncoder | None = None


def shared_text_encoder() -> MiniLMTextEncoder:
    """One MiniLM per process: every ``mini`` instance shares the frozen text tower."""
    global _TEXT_ENCODER
    if _TEXT_ENCODER is None:
        _TEXT_ENCODER = MiniLMTextEncoder()
    return _TEXT_ENCODER


class MiniVLM(VLMBackbone):
    """Frozen-by-default mini backbone: (B,3,H,W) -> (B, L, N, D) tokens; texts -> (B, E)."""

    name = "mini"
    source_dir: str | None = None
    """Directory the weights were loaded from (None: random weights); checkpoints record it
    so that a policy finds the weights it was trained with after a newer default build."""

    def __init__(self, cfg: MiniTowerConfig, pretrained: bool = False,
                 layers: tuple[int, ...] | None = None, meta: dict | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.tower = MiniImageTower(cfg)
        self.heads = MiniHeads(cfg)
        self.pretrained = pretrained
        self.image_size = cfg.image_size
        self.width = cfg.width
        self.text_dim = cfg.embed_dim
        self.layers = tuple(layers) if layers is not None else cfg.layers
        if any(not 0 <= i < cfg.depth for i in self.layers):
            raise ValueError(f"layers {self.layers} must index blocks 0..{cfg.depth - 1}")
        self.num_tokens = cfg.num_tokens
        self.meta = meta or {}

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        outs = self.tower(images)                                  # depth x (B, N, D)
        # Intermediate blocks are the un-normalised residual stream; a parameter-free layer norm
        # gives every returned layer the same scale (the last one already went through norm).
        feats = [outs[i] if i == len(outs) - 1 else F.layer_norm(outs[i], (self.width,))
                 for i in self.layers]
        return torch.stack(feats, dim=1)                           # (B, L, N, D)

    def text_features(self, texts: list[str]) -> torch.Tensor:
        raw = shared_text_encoder().encode(list(texts))            # (B, 384), frozen
        device = self.heads.text_proj.weight.device
        return self.heads.text_embedding(raw.to(device))           # (B, E)

    def patch_text_logits(self, features: torch.Tensor, text: torch.Tensor
                          ) -> torch.Tensor | None:
        # the region term was trained on the final block's patches: usable only when returned
        last = self.cfg.depth - 1
        if last not in self.layers:
            return None
        patches = self.heads.patch_embedding(features[:, self.layers.index(last)])  # (B, N, E)
        scale = self.heads.log_scale_region.exp()
        return scale * torch.einsum("bne,be->bn", patches, text.to(patches.dtype))

    def image_embedding(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, E) pooled image embedding in the joint space (retrieval)."""
        return self.heads.image_embedding(self.tower(images)[-1])

    def patch_embedding(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, N, E) per-patch embeddings (the region term's space)."""
        return self.heads.patch_embedding(self.tower(images)[-1])

    def config(self) -> dict[str, Any]:
        return {"tower": self.cfg.to_json(), "text_encoder": minilm_identity(),
                "format_version": FORMAT_VERSION}


# --------------------------------------------------------------------------- save / load


def save_mini(model: MiniVLM, out_dir: str | Path, meta: dict | None = None) -> Path:
    """Write ``weights.safetensors`` + ``config.json`` into ``out_dir`` (created)."""
    from safetensors.torch import save_file

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(tensors, str(out / WEIGHTS_FILE))
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "tower": model.cfg.to_json(),
           "text_encoder": minilm_identity()} | (meta or {})
    (out / CONFIG_FILE).write_text(json.dumps(doc, indent=2) + "\n")
    return out


def load_mini(path: str | Path, layers: tuple[int, ...] | None = None,
              freeze: bool = True) -> MiniVLM:
    """Load a ``mini`` directory (never unpickles); frozen unless ``freeze=False``."""
    from safetensors.torch import load_file

    path = Path(path)
    cfg_file, weights = path / CONFIG_FILE, path / WEIGHTS_FILE
    if not cfg_file.exists() or not weights.exists():
        raise FileNotFoundError(f"{path} is not a mini VLM directory (needs {CONFIG_FILE} and "
                                f"{WEIGHTS_FILE}); build one with `mrest pretrain-vlm --out DIR`")
    doc = json.loads(cfg_file.read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{cfg_file} is not a {FORMAT} config (format={doc.get('format')!r})")
    model = MiniVLM(MiniTowerConfig.from_json(doc["tower"]), pretrained=True, layers=layers,
                    meta={k: v for k, v in doc.items() if k in ("pretrain", "metrics")})
    model.load_state_dict(load_file(str(weights)), strict=True)
    model.source_dir = str(path.resolve())
    return model.freeze() if freeze else model


# --------------------------------------------------------------------------- cache, factory


def cache_root() -> Path:
    """``$MREST_CACHE`` or ``~/.cache/mrest``."""
    return Path(os.environ.get("MREST_CACHE") or Path.home() / ".cache" / "mrest")


def build(path: str | os.PathLike | None = None, pretrained: bool = True,
          layers: tuple[int, ...] | None = None, freeze: bool = True,
          **tower: Any) -> MiniVLM:
    """A mini VLM from a directory, or with random weights.

    ``path``: a directory written by ``mrest pretrain-vlm``. ``pretrained=False`` gives random
    weights of the tower config ``**tower`` (e.g. ``width=32, depth=2, layers=(0, 1)``) for
    fast tests. ``build_backbone("mini", ...)`` is
    :func:`mrest.pretrain.default_build.build`, which passes the default build's path when
    none is given.
    """
    if not pretrained:
        if path is not None:
            raise ValueError("pass either path or pretrained=False, not both")
        if layers is None and "depth" in tower:
            depth = int(tower["depth"])
            layers = tuple(sorted({max(depth // 2 - 1, 0), depth - 1}))
        if layers is not None:
            tower["layers"] = tuple(layers)
        model = MiniVLM(MiniTowerConfig(**tower), pretrained=False)
        return model.freeze() if freeze else model
    if tower:
        raise ValueError(f"tower options {sorted(tower)} only apply with pretrained=False")
    if path is None:
        raise ValueError("a pretrained mini VLM needs its directory (path=); "
                         "build_backbone('mini') finds the default build")
    return load_mini(path, layers=layers, freeze=freeze)
