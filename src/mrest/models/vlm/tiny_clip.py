"""A tiny random ``CLIPModel`` saved like a real one, for tests and CPU timing.

It goes through exactly the loading path real weights take (``save_pretrained`` then
``from_pretrained(local_files_only=True)``); only its size and weights are fake.
"""

from __future__ import annotations

import json
import string
import tempfile
from pathlib import Path


def save_random_vit_b(directory: str | Path, patch_size: int = 32, seed: int = 0) -> Path:
    """A randomly initialised CLIP of ViT-B/``patch_size`` size (timing without the weights)."""
    return save_tiny_clip(directory, image_size=224, patch_size=patch_size, width=768,
                          layers=12, projection_dim=512, seed=seed, heads=12, mlp_ratio=4,
                          text_width=512, text_layers=12)


def save_tiny_clip(directory: str | Path, *, image_size: int = 32, patch_size: int = 8,
                   width: int = 32, layers: int = 12, projection_dim: int = 16,
                   seed: int = 0, heads: int | None = None, mlp_ratio: int = 2,
                   text_width: int | None = None, text_layers: int = 2) -> Path:
    """Write a random CLIP (vision ``layers`` blocks, char-level tokenizer) to ``directory``."""
    import torch
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    chars = string.ascii_lowercase + string.digits
    vocab = {c: i for i, c in enumerate(chars)}
    vocab.update({c + "</w>": len(chars) + i for i, c in enumerate(chars)})
    bos, eos = len(vocab), len(vocab) + 1
    vocab.update({"<|startoftext|>": bos, "<|endoftext|>": eos})
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "vocab.json").write_text(json.dumps(vocab))
        (Path(tmp) / "merges.txt").write_text("#version: 0.2\n")
        tok = CLIPTokenizer(str(Path(tmp) / "vocab.json"), str(Path(tmp) / "merges.txt"))
    heads = heads or max(1, width // 16)
    tw = text_width or width
    cfg = CLIPConfig(
        text_config=dict(vocab_size=len(vocab), hidden_size=tw, num_hidden_layers=text_layers,
                         num_attention_heads=max(1, tw // 64) if text_width else heads,
                         intermediate_size=mlp_ratio * tw,
                         max_position_embeddings=77, bos_token_id=bos, eos_token_id=eos,
                         pad_token_id=eos),
        vision_config=dict(hidden_size=width, num_hidden_layers=layers,
                           num_attention_heads=heads, intermediate_size=mlp_ratio * width,
                           image_size=image_size, patch_size=patch_size),
        projection_dim=projection_dim,
    )
    torch.manual_seed(seed)
    CLIPModel(cfg).save_pretrained(directory)
    tok.save_pretrained(directory)
    return directory
