"""train.time_budget_s: the plan from the first steps' rate, the schedule laid over it, resume."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file

from mrest.checkpoints.store import load_resume_state
from mrest.configs import apply_overrides
from mrest.models.tiny import tiny_config
from mrest.train.budget import SKIP_STEPS, WINDOW_STEPS, StepBudget, plan_steps
from mrest.train.loop import train
from mrest.train.optim import make_optimizer, make_scheduler, move_horizon


def test_plan_fills_the_remaining_budget_between_done_and_the_configured_steps():
    # 100 s left at 10 steps/s: 970 more steps (3 % kept for epoch ends)
    assert plan_steps(upper=5000, done=60, steps_per_s=10.0, elapsed_s=200.0,
                      budget_s=300.0) == 60 + 970
    assert plan_steps(upper=500, done=60, steps_per_s=10.0, elapsed_s=200.0,
                      budget_s=300.0) == 500
    # the budget already spent: stop where it is, never go back
    assert plan_steps(upper=500, done=60, steps_per_s=10.0, elapsed_s=400.0,
                      budget_s=300.0) == 60


def test_budget_times_windows_after_the_first_steps_and_plans_at_the_latest_rate():
    b = StepBudget(budget_s=1e4, started_s=0.0, upper=100_000, first_step=20)
    start = 20 + SKIP_STEPS
    t, ends = 0.0, []
    for step in range(21, 3000):
        # slow steps before the first window are left out; the rate halves in the middle
        t += 5.0 if step <= start else (0.05 if step <= 1500 else 0.1)
        if b.window_ended(step, t):
            ends.append(step)
            b.accept(b.propose(step, t))
    assert ends[0] == start + WINDOW_STEPS
    assert all(e2 - e1 == WINDOW_STEPS for e1, e2 in zip(ends, ends[1:], strict=False))
    assert b.steps_per_s == pytest.approx(10.0)  # the latest window's rate, not the mean
    t_end = 5.0 * SKIP_STEPS + sum(0.05 if s <= 1500 else 0.1 for s in range(start + 1,
                                                                         ends[-1] + 1))
    assert b.planned == plan_steps(100_000, ends[-1], 10.0, t_end, 1e4)
    assert not b.accept(b.planned) and b.accept(b.planned + 1)  # only a change counts


def test_a_moved_horizon_keeps_the_learning_rate_continuous_and_still_ends_at_zero():
    p = [torch.nn.Parameter(torch.zeros(2, 2))]
    opt = make_optimizer(p, lr=1.0, weight_decay=0.0)
    sched = make_scheduler(opt, 10, 100, movable=True)
    plain = make_scheduler(make_optimizer([torch.nn.Parameter(torch.zeros(1))], 1.0, 0.0),
                           10, 100)
    lrs = []
    for step in range(1, 101):
        opt.step()
        sched.step()
        plain.optimizer.step()
        plain.step()
        if step == 5:  # in the warm-up: re-sized once (the one jump)
            sched = move_horizon(sched, step, 80, warmup_steps=8)
            assert opt.param_groups[0]["lr"] == pytest.approx(5 / 8)
        if step < 5:  # before any move, the same floats as transformers' schedule
            assert opt.param_groups[0]["lr"] == plain.get_last_lr()[0]
        if step in (30, 60):  # after it: the horizon moves, first out, then in
            before = opt.param_groups[0]["lr"]
            sched = move_horizon(sched, step, 90 if step == 30 else 70)
            assert opt.param_groups[0]["lr"] == pytest.approx(before)
        lrs.append(opt.param_groups[0]["lr"])
        if step >= 70:
            break
    decay = lrs[8:]
    assert all(b <= a + 1e-12 for a, b in zip(decay, decay[1:], strict=False))
    assert lrs[-1] == pytest.approx(0.0, abs=1e-12)
    # the moved schedule resumes from its state dict
    again = make_scheduler(opt, 10, 100, movable=True)
    again.load_state_dict(sched.state_dict())
    assert again.lr_lambdas[0].__dict__ == sched.lr_lambdas[0].__dict__


def _cfg(clip_dir, *extra):
    return apply_overrides(tiny_config(clip_dir), ["train.epochs=2", "train.steps_per_epoch=150",
                                                   *extra])


def test_a_spent_budget_stops_mid_epoch_annealed_and_resume_keeps_the_plan(
        tmp_path, clip_dir, dataset):
    planned_at = SKIP_STEPS + WINDOW_STEPS
    cfg = _cfg(clip_dir, "train.time_budget_s=0.001")
    res = train(cfg, dataset, tmp_path / "run", quiet=True)
    assert res.steps == planned_at < 300
    assert res.epochs_done == 2 and res.history[-1]["steps"] == planned_at - 150
    state = load_resume_state(res.checkpoint)
    assert state["planned_steps"] == planned_at
    # the schedule's horizon moved to the plan (spent at once here, so it stops where it is)
    assert state["scheduler"]["lr_lambdas"][0]["total"] == planned_at
    # resumed with more epochs and no budget, the run keeps its plan
    again = train(apply_overrides(cfg, ["train.epochs=4", "train.time_budget_s=none"]),
                  dataset, tmp_path / "run", quiet=True)
    assert again.steps == planned_at


def test_a_budget_that_holds_every_step_trains_the_run_without_one(tmp_path, clip_dir,
                                                                   dataset):
    a = train(_cfg(clip_dir), dataset, tmp_path / "a", quiet=True)
    b = train(_cfg(clip_dir, "train.time_budget_s=1e6"), dataset, tmp_path / "b", quiet=True)
    assert a.steps == b.steps == 300
    wa = load_file(str(a.checkpoint / "policy.safetensors"))
    wb = load_file(str(b.checkpoint / "policy.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert load_resume_state(b.checkpoint)["planned_steps"] == 300
