"""``hf-clip``: real CLIP (``transformers.CLIPModel``) from a local directory or the HF cache.

Offline only: weights are read with ``local_files_only=True``; nothing is downloaded. Image
tokens are the outputs of vision blocks 5, 8 and 11 (0-based, i.e. ``hidden_states[l + 1]``,
the last one being the final block of a 12-block ViT-B), CLS kept, as CLIPSeg extracts them.
The text embedding is CLIP's projected text feature (CLIPSeg's conditional vector). The FiLM
and projection layers that combine them are trainable and live in the policy's slow stage.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from mrest.models.vlm.base import VLMBackbone

HUB_IDS: dict[str, str] = {
    "ViT-B/32": "openai/clip-vit-base-patch32",
    "ViT-B/16": "openai/clip-vit-base-patch16",
}
"""Short model names -> Hugging Face hub ids, for lookup in the local HF cache."""

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
DEFAULT_LAYERS = (5, 8, 11)


class VLMWeightsNotFound(FileNotFoundError):
    """Pretrained weights are not on this machine; the message says how to provide them."""


def _missing_weights_message(what: str, hub_id: str | None) -> str:
    hub = hub_id or "openai/clip-vit-base-patch32"
    return (
        f"CLIP weights not found for {what!r} (offline; mrest never downloads weights). "
        f"To provide them: on a machine with internet run `hf download {hub}`, "
        f"then copy its Hugging Face cache (~/.cache/huggingface/hub) to this machine, or save "
        f"the model to a directory and pass `--vlm-path DIR` (config `vlm.path=DIR`). "
        f"Without CLIP weights use `vlm.backend=mini`."
    )


def resolve_source(model: str = "ViT-B/32", path: str | os.PathLike | None = None
                   ) -> tuple[str, str | None]:
    """(what to pass to ``from_pretrained``, hub id or None) for a name or a local directory."""
    if path is not None:
        p = Path(path).expanduser()
        if not (p / "config.json").is_file():
            raise VLMWeightsNotFound(_missing_weights_message(str(p), None))
        return str(p), None
    if Path(model).expanduser().is_dir():
        return str(Path(model).expanduser()), None
    hub_id = HUB_IDS.get(model, model)
    return hub_id, hub_id


def local_weights_available(model: str = "ViT-B/32", path: str | os.PathLike | None = None
                            ) -> bool:
    """True when :func:`build` would find weights without touching the network."""
    try:
        src, hub_id = resolve_source(model, path)
    except VLMWeightsNotFound:
        return False
    if hub_id is None:
        return True
    try:
        from huggingface_hub import try_to_load_from_cache

        return isinstance(try_to_load_from_cache(hub_id, "config.json"), str)
    except Exception:
        return False


class HFClipBackbone(VLMBackbone):
    """CLIP ViT from ``transformers``; hierarchical patch+CLS tokens and projected text."""

    name = "hf-clip"

    def __init__(self, model: str = "ViT-B/32", path: str | os.PathLike | None = None,
                 layers: tuple[int, ...] = DEFAULT_LAYERS):
        super().__init__()
        from transformers import AutoTokenizer, CLIPModel
        from transformers.utils import logging as hf_logging

        src, hub_id = resolve_source(model, path)
        hf_logging.disable_progress_bar()
        try:
            clip = CLIPModel.from_pretrained(src, local_files_only=True)
            self.tokenizer = AutoTokenizer.from_pretrained(src, local_files_only=True)
        except OSError as e:
            raise VLMWeightsNotFound(_missing_weights_message(model if path is None else
                                                              str(path), hub_id)) from e
        vcfg = clip.config.vision_config
        if max(layers) >= vcfg.num_hidden_layers:
            raise ValueError(f"hf-clip: layers {layers} need >= {max(layers) + 1} vision "
                             f"blocks; this model has {vcfg.num_hidden_layers}")
        self.vision = clip.vision_model
        self.text = clip.text_model
        self.text_projection = clip.text_projection
        self.source = src if hub_id is None else hub_id
        self.pretrained = True
        self.image_size = int(vcfg.image_size)
        self.patch_size = int(vcfg.patch_size)
        self.width = int(vcfg.hidden_size)
        self.text_dim = int(clip.config.projection_dim)
        self.layers = tuple(int(x) for x in layers)
        self.num_tokens = (self.image_size // self.patch_size) ** 2 + 1
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)

    def config(self) -> dict[str, Any]:
        return {"source": self.source, "patch_size": self.patch_size}

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        # images: (B, 3, H, W) in [0, 1]
        if images.shape[-2:] != (self.image_size, self.image_size):
            images = F.interpolate(images, size=(self.image_size, self.image_size),
                                   mode="bilinear", align_corners=False, antialias=True)
        x = (images - self.mean) / self.std
        out = self.vision(pixel_values=x, output_hidden_states=True)
        # hidden_states[0] is the embedding output; block l's output is hidden_states[l + 1]
        return torch.stack([out.hidden_states[l + 1] for l in self.layers], dim=1)  # (B,L,N,D)

    def text_features(self, texts: list[str]) -> torch.Tensor:
        device = self.text_projection.weight.device
        enc = self.tokenizer(list(texts), padding=True, truncation=True, return_tensors="pt")
        out = self.text(input_ids=enc["input_ids"].to(device),
                        attention_mask=enc["attention_mask"].to(device))
        return self.text_projection(out.pooler_output)  # (B, T)


def build(model: str = "ViT-B/32", path: str | os.PathLike | None = None,
          layers: tuple[int, ...] = DEFAULT_LAYERS, **_: Any) -> HFClipBackbone:
    """Factory for ``build_backbone("hf-clip", ...)``; unknown keyword arguments are ignored."""
    return HFClipBackbone(model=model, path=path, layers=layers)
