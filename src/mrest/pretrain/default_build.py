"""The default ``mini`` build: shipped in the package, found in the cache, or pretrained once.

The shipped build (``mrest/models/vlm/weights/mini-default``) is used while it matches the
current recipe of the ``default`` pretraining preset; otherwise the build lives in
``$MREST_CACHE/vlm/mini-<recipe hash>`` and is pretrained there on first use (a few minutes on
2 CPU cores). :func:`build` is the factory behind ``build_backbone("mini", ...)``: the model of
:mod:`mrest.models.vlm.mini`, from the default build when no path is given.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrest.models.vlm import mini
from mrest.models.vlm.mini import CONFIG_FILE, PACKAGED_DIR, WEIGHTS_FILE, MiniVLM, cache_root


def default_build_dir(preset: str = "default") -> Path:
    """Cache directory of a preset's build, keyed by a hash of its full recipe."""
    from mrest.pretrain.config import pretrain_preset

    return cache_root() / "vlm" / f"mini-{pretrain_preset(preset).recipe_hash()}"


@dataclass(frozen=True)
class EnsureResult:
    """Where the mini weights are and how they got there."""

    path: Path
    """Directory with weights.safetensors + config.json."""
    action: str
    """``"packaged"``, ``"reused"`` (found in the cache) or ``"built"``."""
    seconds: float
    """Time this call took (the build time when ``action == "built"``)."""

    def describe(self) -> str:
        what = {"packaged": "using the mini VLM shipped with mrest",
                "reused": "reusing the mini VLM built earlier",
                "built": "built the mini VLM (pretrained here, once)"}[self.action]
        return f"{what} at {self.path} ({self.seconds:.1f} s)"


def _is_build(path: Path) -> bool:
    return (path / CONFIG_FILE).exists() and (path / WEIGHTS_FILE).exists()


def _recipe_hash_of(path: Path) -> str | None:
    try:
        return json.loads((path / CONFIG_FILE).read_text())["pretrain"]["recipe_hash"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def ensure_mini_backbone(preset: str = "default", build_if_missing: bool = True,
                         progress: bool = True) -> EnsureResult:
    """Find the default mini build (package, then cache) or build it into the cache once.

    The packaged build is used only while it matches the current recipe of ``preset`` (a
    recipe change makes it stale, and the cache path then holds the rebuilt one).
    """
    from mrest.pretrain.config import pretrain_preset

    t0 = time.perf_counter()
    recipe = pretrain_preset(preset).recipe_hash()
    if _is_build(PACKAGED_DIR) and _recipe_hash_of(PACKAGED_DIR) == recipe:
        return EnsureResult(PACKAGED_DIR, "packaged", time.perf_counter() - t0)
    target = default_build_dir(preset)
    if _is_build(target):
        return EnsureResult(target, "reused", time.perf_counter() - t0)
    if not build_if_missing:
        raise FileNotFoundError(f"no mini VLM build at {target}; run `mrest pretrain-vlm`")
    import shutil

    from mrest.pretrain.pipeline import pretrain_mini

    # Build into a private directory and rename: a crash never leaves a half-written build.
    tmp = target.with_name(target.name + f".tmp{os.getpid()}")
    if progress:
        import sys

        print(f"mini VLM: no build found; pretraining it once into {target} "
              f"(preset {preset!r}; the default takes a few minutes on 2 CPU cores)",
              file=sys.stderr, flush=True)
    try:
        pretrain_mini(pretrain_preset(preset), tmp, progress=progress)
        if _is_build(target):  # another process finished first; keep its build
            shutil.rmtree(tmp)
        else:
            tmp.replace(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return EnsureResult(target, "built", time.perf_counter() - t0)


def build(path: str | os.PathLike | None = None, pretrained: bool = True,
          layers: tuple[int, ...] | None = None, freeze: bool = True,
          **tower: Any) -> MiniVLM:
    """Factory behind ``build_backbone("mini", ...)``.

    ``path``: a directory written by ``mrest pretrain-vlm``. Without it, the default build is
    used (and pretrained on first use, a few minutes on 2 cores: see
    :func:`ensure_mini_backbone`). ``pretrained=False`` gives random weights of the tower
    config ``**tower`` (e.g. ``width=32, depth=2, layers=(0, 1)``) for fast tests.
    """
    if pretrained and path is None and not tower:
        path = ensure_mini_backbone().path
    return mini.build(path, pretrained=pretrained, layers=layers, freeze=freeze, **tower)
