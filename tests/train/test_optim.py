"""The warm-up + cosine LR schedule (transformers' get_cosine_schedule_with_warmup) against the
closed form mrest used to compute by hand, and its resume through resume.pt's loader."""

from __future__ import annotations

import io
import math

import pytest
import torch

from mrest.train.optim import make_optimizer, make_scheduler

LR = 3e-4


def closed_form(step: int, warmup: int, total: int) -> float:
    """Linear 0 -> LR over ``warmup`` steps, then cosine LR -> 0 at ``total``."""
    if warmup > 0 and step < warmup:
        return LR * (step / warmup)
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return LR * (0.5 * (1.0 + math.cos(math.pi * progress)))


def _setup(warmup: int, total: int):
    params = [torch.nn.Parameter(torch.zeros(3, 2)), torch.nn.Parameter(torch.zeros(3))]
    opt = make_optimizer(params, LR, weight_decay=0.1)  # two groups: decay and no decay
    return params, opt, make_scheduler(opt, warmup, total)


def _lrs(opt) -> list[float]:
    return [g["lr"] for g in opt.param_groups]


@pytest.mark.parametrize("warmup, total", [(10, 100), (0, 50), (3, 7), (1, 1), (25, 26)])
def test_lr_at_every_step_is_the_closed_form(warmup, total) -> None:
    params, opt, sched = _setup(warmup, total)
    got = []
    for _ in range(total + 1):  # every step the training loop reaches, 0 .. total
        got.append(_lrs(opt))
        opt.step()
        sched.step()
    for step, lrs in enumerate(got):
        want = closed_form(step, warmup, total)
        assert lrs == [want, want], step  # bit for bit: the same arithmetic
    assert got[0] == [0.0, 0.0] if warmup else got[0] == [LR, LR]
    if warmup < total:
        assert got[-1] == pytest.approx([0.0, 0.0], abs=1e-20)  # cosine ends at 0
        assert got[warmup] == pytest.approx([LR, LR], rel=1e-15)  # the peak


def test_resume_restores_the_schedule() -> None:
    warmup, total, cut = 4, 30, 11
    _, opt, sched = _setup(warmup, total)
    straight = []
    for _ in range(total):
        opt.step()
        sched.step()
        straight.append(_lrs(opt))

    _, opt, sched = _setup(warmup, total)
    for _ in range(cut):
        opt.step()
        sched.step()
    buf = io.BytesIO()  # the round trip of resume.pt (loaded with weights_only=True)
    torch.save({"optimizer": opt.state_dict(), "scheduler": sched.state_dict()}, buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    _, opt2, sched2 = _setup(warmup, total)
    opt2.load_state_dict(state["optimizer"])
    sched2.load_state_dict(state["scheduler"])
    assert sched2.last_epoch == cut and _lrs(opt2) == straight[cut - 1]
    resumed = []
    for _ in range(total - cut):
        opt2.step()
        sched2.step()
        resumed.append(_lrs(opt2))
    assert resumed == straight[cut:]


def test_scaled_parameters_follow_the_schedule_at_their_fraction_of_the_rate() -> None:
    head = [torch.nn.Parameter(torch.zeros(3, 2)), torch.nn.Parameter(torch.zeros(3))]
    backbone = [torch.nn.Parameter(torch.zeros(4, 4)), torch.nn.Parameter(torch.zeros(4))]
    opt = make_optimizer(head + backbone, LR, weight_decay=0.1, scaled=backbone, lr_scale=0.1)
    assert [len(g["params"]) for g in opt.param_groups] == [1, 1, 1, 1]
    assert [g["weight_decay"] for g in opt.param_groups] == [0.1, 0.0, 0.1, 0.0]
    assert opt.param_groups[2]["params"][0] is backbone[0]
    sched = make_scheduler(opt, 5, 40)
    for step in range(41):
        want = closed_form(step, 5, 40)
        assert _lrs(opt) == pytest.approx([want, want, 0.1 * want, 0.1 * want], abs=1e-15)
        opt.step()
        sched.step()


def test_a_scale_of_one_keeps_the_optimiser_of_a_single_rate() -> None:
    params = [torch.nn.Parameter(torch.zeros(3, 2)), torch.nn.Parameter(torch.zeros(3))]
    plain = make_optimizer(params, LR, weight_decay=0.1)
    same = make_optimizer(params, LR, weight_decay=0.1, scaled=params[:1], lr_scale=1.0)
    assert same.state_dict()["param_groups"] == plain.state_dict()["param_groups"]
