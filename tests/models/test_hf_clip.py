"""hf-clip loads a real CLIPModel directory offline and returns hierarchical tokens."""

from __future__ import annotations

import pytest
import torch

from mrest.models.vlm import build_backbone
from mrest.models.vlm.hf_clip import VLMWeightsNotFound, local_weights_available
from mrest.models.vlm.tiny_clip import save_tiny_clip


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    return save_tiny_clip(tmp_path_factory.mktemp("clip"), image_size=32, patch_size=8)


def test_loads_through_real_path_and_shapes(clip_dir):
    vlm = build_backbone("hf-clip", path=clip_dir).freeze()
    assert vlm.layers == (5, 8, 11) and vlm.num_tokens == 17 and vlm.pretrained
    img = torch.rand(2, 3, 48, 40)  # resized inside
    feats = vlm.image_features(img)
    assert feats.shape == (2, 3, 17, vlm.width)
    txt = vlm.text_features(["pick up the red block", "push"])
    assert txt.shape == (2, vlm.text_dim)
    assert not torch.allclose(txt[0], txt[1])


def test_layers_are_distinct_blocks(clip_dir):
    from transformers import CLIPModel

    vlm = build_backbone("hf-clip", path=clip_dir)
    ref = CLIPModel.from_pretrained(clip_dir, local_files_only=True).vision_model
    x = torch.rand(1, 3, 32, 32)
    xn = (x - vlm.mean) / vlm.std
    hs = ref(pixel_values=xn, output_hidden_states=True).hidden_states
    feats = vlm.image_features(x)
    # block 11 is the last of 12 blocks: hidden_states[12]
    torch.testing.assert_close(feats[:, 2], hs[12])
    torch.testing.assert_close(feats[:, 0], hs[6])


def test_identity_is_stable_and_weight_sensitive(clip_dir, tmp_path):
    a = build_backbone("hf-clip", path=clip_dir).identity()
    b = build_backbone("hf-clip", path=clip_dir).identity()
    assert a == b
    other = save_tiny_clip(tmp_path / "other", seed=1)
    assert build_backbone("hf-clip", path=other).identity()["weights_sha256"] != \
        a["weights_sha256"]


def test_missing_weights_error_says_how_to_provide(tmp_path):
    with pytest.raises(VLMWeightsNotFound, match="hf download"):
        build_backbone("hf-clip", path=tmp_path / "nowhere")
    assert not local_weights_available(path=tmp_path / "nowhere")


def test_too_few_layers_rejected(tmp_path):
    d = save_tiny_clip(tmp_path / "short", layers=6)
    with pytest.raises(ValueError, match="vision blocks"):
        build_backbone("hf-clip", path=d)
