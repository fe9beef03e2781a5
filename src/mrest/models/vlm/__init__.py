"""VLM backends behind one interface, built by name with lazy imports.

>>> vlm = build_backbone("hf-clip", path="/path/to/clip")   # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from mrest.models.vlm.base import VLMBackbone, weights_hash

__all__ = ["VLMBackbone", "build_backbone", "register_backbone", "available_backbones",
           "weights_hash"]

_FACTORIES: dict[str, Callable[..., VLMBackbone]] = {}
# Built-in backends, imported only when first built (keeps `import mrest` light). A backend
# module either defines the named factory or calls register_backbone(name, ...) at import.
# "mini" without a path means the default build, which may have to be pretrained first: its
# factory lives with the pretraining (mrest.pretrain), above the model (models.vlm.mini).
_LAZY: dict[str, str] = {
    "hf-clip": "mrest.models.vlm.hf_clip:build",
    "mini": "mrest.pretrain.default_build:build",
}


def register_backbone(name: str, factory: Callable[..., VLMBackbone]) -> None:
    """Make ``build_backbone(name, **kwargs)`` call ``factory(**kwargs)``."""
    _FACTORIES[name] = factory


def available_backbones() -> list[str]:
    return sorted(set(_FACTORIES) | set(_LAZY))


def build_backbone(name: str, **kwargs) -> VLMBackbone:
    """Build a backend by name (lazy import for built-ins)."""
    if name not in _FACTORIES:
        if name not in _LAZY:
            raise ValueError(f"unknown VLM backend {name!r}; known: {available_backbones()}")
        module, attr = _LAZY[name].split(":")
        mod = importlib.import_module(module)
        if name not in _FACTORIES:  # the module did not register itself
            _FACTORIES[name] = getattr(mod, attr)
    return _FACTORIES[name](**kwargs)
