"""Typed presets and overrides: parsed by the dataclass field type, never eval'd."""

from __future__ import annotations

import pytest

from mrest.configs import Config, apply_overrides, preset


def test_presets_differ_in_numbers_only():
    paper, cpu = preset("paper"), preset("cpu")
    assert (paper.train.batch_size, paper.train.epochs, paper.train.lr) == (16, 60, 1e-4)
    assert paper.policy.wrist_widths == (64, 128, 256, 512) and paper.policy.width == 256
    assert (paper.policy.fusion_layers, paper.policy.heads, paper.policy.ff_dim) == (3, 8, 768)
    assert paper.train.warmup_epochs == 5 and paper.train.weight_decay == 0.01
    assert cpu.policy.wrist_image_size < paper.policy.wrist_image_size
    assert type(cpu) is type(paper)
    with pytest.raises(ValueError, match="unknown preset"):
        preset("gpu")


def test_overrides_are_typed():
    cfg = apply_overrides(preset("cpu"), [
        "train.epochs=3", "train.lr=3e-4", "vlm.finetune=yes", "vlm.path=/w",
        "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1", "augment.hue=0,0.1",
        "policy.image_size=none",
        "train.steps_per_epoch=7"])
    assert cfg.train.epochs == 3 and cfg.train.lr == 3e-4 and cfg.vlm.finetune is True
    assert cfg.vlm.path == "/w" and cfg.policy.wrist_widths == (8, 16)
    assert cfg.augment.hue == (0.0, 0.1) and cfg.policy.image_size is None
    assert cfg.train.steps_per_epoch == 7
    assert preset("cpu").train.epochs != 3  # the preset itself is untouched


@pytest.mark.parametrize("bad", ["train.epochs=__import__('os')", "train.nope=1", "train=1",
                                 "vlm.finetune=maybe", "augment.hue=1,2,3", "epochs"])
def test_bad_overrides_rejected(bad):
    with pytest.raises(ValueError):
        apply_overrides(preset("cpu"), [bad])


def test_round_trip_through_dict():
    cfg = apply_overrides(preset("paper"), ["policy.wrist_blocks=1,1,1,1"])
    assert Config.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("bad, field", [
    ("train.epochs=-1", "train.epochs"), ("train.steps_per_epoch=0", "train.steps_per_epoch"),
    ("train.batch_size=0", "train.batch_size"), ("policy.heads=3", "policy.heads"),
    ("policy.width=0", "policy.width"), ("train.lr=nan", "train.lr"),
    ("train.lr=0", "train.lr"), ("train.grad_clip=inf", "train.grad_clip"),
    ("vlm.backend=nosuch", "vlm.backend"), ("train.device=gpu", "train.device"),
    ("policy.wrist_widths=8,16", "policy.wrist_blocks"), ("augment.jitter_p=2", "jitter_p"),
    ("augment.hue=0.4,0.1", "augment.hue"), ("train.seed=-1", "train.seed")])
def test_validation_names_the_field(bad, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        apply_overrides(preset("cpu"), [bad])


def test_every_preset_is_valid():
    for name in ("paper", "cpu"):
        assert preset(name).validate() is not None
    assert Config.from_dict({"train": {"epochs": -1}}).train.epochs == -1  # loading: as is
