"""A tiny random ``CLIPModel`` saved like a real one, for tests and CPU timing.

It goes through exactly the loading path real weights take (``save_pretrained`` then
``from_pretrained(local_files_only=True)``); only its size and weights are fake.
"""

from __future__ import annotations

import json
import string
import tempfile
from pathlib import Path


def save_tiny_clip(directory: str | Path, *, image_size: int = 32, patch_size: int = 8,
                   width: int = 32, layers: int = 12, projection_dim: int = 16,
                   seed: int = 0) -> Path:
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
    heads = max(1, width // 16)
    cfg = CLIPConfig(
        text_config=dict(vocab_size=len(vocab), hidden_size=width, num_hidden_layers=2,
                         num_attention_heads=heads, intermediate_size=2 * width,
                         max_position_embeddings=77, bos_token_id=bos, eos_token_id=eos,
                         pad_token_id=eos),
        vision_config=dict(hidden_size=width, num_hidden_layers=layers,
                           num_attention_heads=heads, intermediate_size=2 * width,
                           image_size=image_size, patch_size=patch_size),
        projection_dim=projection_dim,
    )
    torch.manual_seed(seed)
    CLIPModel(cfg).save_pretrained(directory)
    tok.save_pretrained(directory)
    return directory
