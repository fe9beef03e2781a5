"""The default mini build: pretrained once into the cache then reused; the shipped build is
current and genuinely pretrained, and ``build_backbone("mini")`` loads it."""

from __future__ import annotations

import json

import pytest
import torch

from mrest.models.vlm import build_backbone
from mrest.models.vlm.mini import load_mini
from mrest.pretrain.default_build import ensure_mini_backbone


@pytest.mark.slow
def test_ensure_builds_tiny_once_then_reuses(tmp_path, monkeypatch):
    monkeypatch.setenv("MREST_CACHE", str(tmp_path))
    first = ensure_mini_backbone("tiny", progress=False)
    assert first.action == "built" and "built" in first.describe()
    doc = json.loads((first.path / "config.json").read_text())
    held = doc["metrics"]["heldout_pairs"]
    assert 0 <= held["retrieval"]["image_to_text_top1"] <= 1
    assert held["retrieval"]["chance"] == pytest.approx(1 / 8)
    assert (first.path / "report.json").exists()
    assert not list(tmp_path.glob("vlm/*.tmp*"))
    second = ensure_mini_backbone("tiny", progress=False)
    assert second.action == "reused" and second.path == first.path
    vlm = load_mini(second.path)
    assert vlm.image_features(torch.rand(1, 3, 64, 64)).shape == (1, 2, vlm.num_tokens, 32)


def test_shipped_default_build_is_used_and_genuinely_pretrained():
    from mrest.pretrain.config import pretrain_preset

    res = ensure_mini_backbone(build_if_missing=False, progress=False)
    assert res.action == "packaged" and "shipped" in res.describe()
    doc = json.loads((res.path / "config.json").read_text())
    assert doc["pretrain"]["recipe_hash"] == pretrain_preset("default").recipe_hash()
    held = doc["metrics"]["heldout_pairs"]
    chance = held["retrieval"]["chance"]
    assert held["retrieval"]["image_to_text_top1"] > 20 * chance
    assert held["localisation"]["accuracy"] > held["localisation"]["caption_agnostic"] + 0.2
    vlm = build_backbone("mini")
    assert vlm.pretrained and not any(p.requires_grad for p in vlm.parameters())
    feats = vlm.image_features(torch.rand(1, 3, 64, 64))
    assert feats.shape == (1, len(vlm.layers), vlm.num_tokens, vlm.width)
    assert torch.isfinite(feats).all()
    assert (res.path / "weights.safetensors").stat().st_size < 25 * 2**20
