"""train.ema_decay: the checkpoint holds the weights' average, and resuming continues exactly."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file

from mrest.checkpoints.store import load_policy, load_resume_state
from mrest.configs import apply_overrides
from mrest.models.tiny import tiny_config
from mrest.train.ema import WeightEMA
from mrest.train.loop import train


def test_average_follows_the_ramped_decay_and_swaps_in_and_out():
    p = torch.nn.Parameter(torch.zeros(3))
    ema = WeightEMA([p], decay=0.9)
    assert ema.rate(1) == pytest.approx(2 / 11) and ema.rate(10_000) == 0.9
    want = torch.zeros(3)
    for step, value in enumerate((1.0, 2.0, 4.0, 8.0), start=1):
        with torch.no_grad():
            p.fill_(value)
        ema.update(step)
        d = ema.rate(step)
        want = d * want + (1 - d) * value
    assert torch.allclose(ema.shadow[0], want)
    with ema.averaged() as online:
        assert torch.allclose(p.detach(), want) and torch.equal(online[0], torch.full((3,), 8.0))
    assert torch.equal(p.detach(), torch.full((3,), 8.0))


@pytest.mark.parametrize("decay", [0.0, 1.0, 1.5, -0.1])
def test_decay_outside_the_open_interval_is_refused(decay):
    with pytest.raises(ValueError, match="ema_decay"):
        WeightEMA([torch.nn.Parameter(torch.zeros(1))], decay)


def test_config_refuses_a_decay_of_one(clip_dir):
    with pytest.raises(ValueError, match="train.ema_decay must be below 1"):
        apply_overrides(tiny_config(clip_dir), ["train.ema_decay=1"]).validate()


def _weights(run) -> dict[str, torch.Tensor]:
    return load_file(str(run / "checkpoint" / "policy.safetensors"))


def test_checkpoint_saves_the_average_and_resume_continues_exactly(tmp_path, clip_dir, dataset):
    cfg = apply_overrides(tiny_config(clip_dir), ["train.epochs=3", "train.steps_per_epoch=3",
                                                  "train.ema_decay=0.5"])
    a = train(cfg, dataset, tmp_path / "a", quiet=True)
    train(cfg, dataset, tmp_path / "b", stop_after_epoch=1, quiet=True)
    b = train(cfg, dataset, tmp_path / "b", quiet=True)
    assert a.steps == b.steps == 9
    wa, wb = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    # the saved weights are the average, not the optimiser's last step ...
    state = load_resume_state(tmp_path / "a" / "checkpoint")
    policy = load_policy(tmp_path / "a" / "checkpoint")
    params = policy.trainable_parameters()
    online = state["ema_online"]
    assert len(online) == len(params)
    assert any(not torch.equal(p.detach(), o) for p, o in zip(params, online, strict=True))
    # the averaging never touches the optimiser's path: the same run without it saves
    # exactly the online weights the averaging run kept for resuming
    plain = train(apply_overrides(cfg, ["train.ema_decay=0"]), dataset, tmp_path / "c",
                  quiet=True)
    assert plain.steps == 9
    wc = _weights(tmp_path / "c")
    ids = {id(p): n for n, p in policy.named_parameters()}
    for p, o in zip(params, online, strict=True):
        assert torch.equal(wc[ids[id(p)]], o), ids[id(p)]


def test_resume_of_an_unaveraged_run_with_averaging_is_refused(tmp_path, clip_dir, dataset):
    cfg = apply_overrides(tiny_config(clip_dir), ["train.epochs=2", "train.steps_per_epoch=1"])
    train(cfg, dataset, tmp_path / "r", stop_after_epoch=1, quiet=True)
    with pytest.raises(Exception, match="ema_decay"):
        train(apply_overrides(cfg, ["train.ema_decay=0.9"]), dataset, tmp_path / "r",
              quiet=True)
