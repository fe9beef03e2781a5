"""Typed configuration and named presets of ``mrest pretrain-vlm``."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace

from mrest.models.vlm.mini_tower import MiniTowerConfig
from mrest.pretrain.scenes import SceneRanges


@dataclass(frozen=True)
class PretrainConfig:
    """Everything that determines a mini build (together with the code version)."""

    tower: MiniTowerConfig = field(default_factory=MiniTowerConfig)
    """Image tower architecture."""
    scenes: SceneRanges = field(default_factory=SceneRanges)
    """Ranges of the random corpus scenes."""
    n_train: int = 4000
    """Training scenes (one caption and one region caption per object each)."""
    n_eval: int = 300
    """Scenes in each evaluation set (held-out pairs; seen pairs)."""
    gallery: int = 100
    """Retrieval gallery size: top-1 is measured among this many images/captions."""
    steps: int = 250
    """Optimiser steps."""
    batch_size: int = 128
    """Scenes per step."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, cosine decay)."""
    weight_decay: float = 0.05
    """AdamW weight decay (not applied to norms, biases, position embeddings, scales)."""
    warmup: float = 0.05
    """Fraction of steps spent warming up."""
    hard_negatives: bool = True
    """Add a colour-swapped / relation-flipped caption per training scene as a negative."""
    region_weight: float = 0.5
    """Weight of each region-level term (grounding and object contrast)."""
    seed: int = 0
    """Seed of corpus, initialisation and batch order."""
    threads: int = 0
    """torch intra-op threads; 0 = auto: the idle cores (at least 1). On a shared, overloaded
    box one thread is ~3x faster than two, which spin waiting for each other."""

    def to_json(self) -> dict:
        d = asdict(self)
        d["tower"] = self.tower.to_json()
        d["scenes"] = {k: list(v) if isinstance(v, tuple) else v
                       for k, v in asdict(self.scenes).items()}
        return d

    def recipe_hash(self) -> str:
        """Short hash of the recipe (threads excluded: it changes speed, not the recipe)."""
        d = self.to_json()
        d.pop("threads")
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob + f"v{RECIPE_VERSION}".encode()).hexdigest()[:10]


RECIPE_VERSION = 2
"""Bump when a code change alters what a config builds, so cached builds are not reused."""

PRESETS: dict[str, PretrainConfig] = {
    # For tests: seconds.
    "tiny": PretrainConfig(tower=MiniTowerConfig(width=32, depth=2, heads=2, layers=(0, 1),
                                                 embed_dim=32, stem_channels=(8, 16)),
                           n_train=32, n_eval=16, gallery=8, steps=3, batch_size=16),
    # The shipped default: within 10 minutes on 2 CPU cores.
    "default": PretrainConfig(),
    # For users with time: wider, deeper, more data and steps (tens of minutes on CPU).
    "large": PretrainConfig(tower=MiniTowerConfig(width=192, depth=6, heads=6, layers=(1, 3, 5)),
                            n_train=30000, n_eval=1000, steps=3000, batch_size=256),
}


def pretrain_preset(name: str, **overrides) -> PretrainConfig:
    """A named preset with optional field overrides."""
    if name not in PRESETS:
        raise KeyError(f"unknown pretrain preset {name!r}; choose from {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides) if overrides else PRESETS[name]
