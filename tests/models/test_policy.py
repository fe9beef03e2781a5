"""The MResT policy: shapes, staged == monolithic under the schedule, missing inputs, frozen VLM."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from model_test_utils import (
    random_train_batch,
    tiny_augment,
    tiny_policy_cfg,
    tiny_stages,
    tiny_streams,
)

from mrest.models.policy import MResTPolicy
from mrest.models.vlm import build_backbone
from mrest.policy_api import StagedPolicy, StageInputs
from mrest.schedule import schedule_episode
from mrest.streams import NS_PER_S
from schedule_reference import IncrementalSchedule

INSTR = "pick up the red block"


def make_policy(clip_dir, first_person="wrist_rgb", latency=(0.0, 0.0, 0.0), ft_window=1,
                finetune=False, target_token=False, fast_text=False,
                action_chunk=1, target_lead=None, fusion_token_pool=1) -> MResTPolicy:
    from dataclasses import replace

    from mrest.stage_chain import resolve_chain
    from mrest.streams import StreamKind

    streams = tiny_streams(first_person=first_person)
    stages = resolve_chain(tiny_stages(first_person, latency), streams,
                           windows={StreamKind.FORCE_TORQUE: ft_window})
    torch.manual_seed(0)
    vlm = build_backbone("hf-clip", path=clip_dir)
    cfg = replace(tiny_policy_cfg(), ft_window=ft_window, target_token=target_token,
                  fast_text=fast_text, action_chunk=action_chunk,
                  target_relative=target_lead is not None, fusion_token_pool=fusion_token_pool)
    return MResTPolicy(cfg, streams, stages, vlm,
                       augment=tiny_augment(), finetune_vlm=finetune, target_lead=target_lead)


def fake_episode(streams, seconds=1.0, seed=0):
    rng = np.random.default_rng(seed)
    times, data = {}, {}
    for name, spec in streams.items():
        n = int(seconds * spec.rate_hz)
        period = NS_PER_S / spec.rate_hz
        # jittered capture, first sample a little after 0 so early ticks see "missing"
        t = (np.arange(n) * period + rng.uniform(0.2, 0.9, n) * period).astype(np.int64)
        times[name] = t
        if spec.dtype == "uint8":
            data[name] = rng.integers(0, 256, (n, *spec.shape), dtype=np.uint8)
        else:
            data[name] = rng.normal(size=(n, *spec.shape)).astype(np.float32)
    return times, data


def inputs_from(data, stream_idx: dict[str, tuple[int, ...]]) -> StageInputs:
    """One-row StageInputs from sample indices (-1 = missing -> zeros + mask)."""
    si = StageInputs(instruction=[INSTR])
    for s, idx in stream_idx.items():
        idx = np.asarray(idx)
        x = data[s][np.clip(idx, 0, None)].copy()
        x[idx < 0] = 0
        si.streams[s] = torch.from_numpy(x)[None]
        si.stream_missing[s] = torch.from_numpy(idx < 0)[None]
    return si


def test_implements_staged_policy_protocol(tiny_clip_dir):
    p = make_policy(tiny_clip_dir)
    assert isinstance(p, StagedPolicy)
    assert [s.name for s in p.stages] == ["slow", "mid", "fast"]


@pytest.mark.parametrize("latency,target,pool", [((0.0, 0.0, 0.0), False, 1),
                                                 ((0.12, 0.03, 0.0), False, 1),
                                                 ((0.12, 0.03, 0.0), True, 1),
                                                 ((0.12, 0.03, 0.0), True, 2)])
def test_staged_with_caching_equals_monolithic(tiny_clip_dir, latency, target, pool):
    p = make_policy(tiny_clip_dir, latency=latency, ft_window=3, target_token=target,
                    fusion_token_pool=pool).eval()
    times, data = fake_episode(p.streams, seconds=0.8)
    t_end = int(0.8 * NS_PER_S)
    # staged: tick every stage at its rate on a virtual clock, cache outputs per tick
    outputs: dict[str, list] = {s.name: [] for s in p.stages}
    staged = []
    with torch.no_grad():
        for tp in IncrementalSchedule(p.stages).run_until(t_end, times):
            si = inputs_from(data, tp.stream_idx)
            for up, k in tp.upstream_tick.items():
                si.upstream[up] = outputs[up][k] if k >= 0 else None
                si.upstream_missing[up] = torch.tensor([k < 0])
            out = p.stage_forward(tp.stage, si)
            outputs[tp.stage].append(out)
            if tp.stage == "fast":
                staged.append(out)
    # monolithic: the whole chain per control tick, no cache
    sched = schedule_episode(p.stages, times, t_end)
    fast, mid, slow = sched["fast"], sched["mid"], sched["slow"]
    mono = []
    with torch.no_grad():
        for j in range(len(fast)):
            m = int(fast.upstream_tick["mid"][j])
            s = int(mid.upstream_tick["slow"][max(m, 0)])
            fi = inputs_from(data, {k: tuple(v[j]) for k, v in fast.stream_idx.items()})
            mi = inputs_from(data, {k: tuple(v[max(m, 0)]) for k, v in mid.stream_idx.items()})
            si = inputs_from(data, {k: tuple(v[max(s, 0)]) for k, v in slow.stream_idx.items()})
            fi.upstream_missing["mid"] = torch.tensor([m < 0])
            mi.upstream_missing["slow"] = torch.tensor([s < 0])
            mono.append(p.monolithic_action({"slow": si, "mid": mi, "fast": fi}))
    assert len(staged) == len(mono) == len(fast) > 50
    assert any(fast.upstream_tick["mid"] < 0) == (latency[1] > 0)
    for a, b in zip(staged, mono, strict=True):
        assert a.shape == (1, 4)
        assert torch.equal(a, b)


def test_stream_names_come_from_stage_specs(tiny_clip_dir):
    p = make_policy(tiny_clip_dir, first_person="first_person_rgb").eval()
    assert p.wrist_stream == "first_person_rgb"
    si = StageInputs(instruction=[INSTR])
    si.streams["first_person_rgb"] = torch.zeros(1, 1, 24, 24, 3, dtype=torch.uint8)
    out = p.stage_forward("mid", si)
    assert out.shape == (1, 2, 32)


def test_missing_inputs_use_learned_embeddings_not_zeros(tiny_clip_dir):
    p = make_policy(tiny_clip_dir).eval()
    z = torch.zeros(2, 1, 24, 24, 3, dtype=torch.uint8)
    si = StageInputs(streams={"third_person_rgb": z},
                     stream_missing={"third_person_rgb": torch.tensor([[True], [False]])},
                     instruction=[INSTR, INSTR])
    tok = p.stage_forward("slow", si)
    assert torch.equal(tok[0], p.slow_missing[0])
    assert not torch.equal(tok[1], p.slow_missing[0])
    # a missing fast input changes the action vs a zero-valued present one
    fi = StageInputs(streams={"force_torque": torch.zeros(1, 1, 6),
                              "proprio": torch.zeros(1, 1, 4)},
                     stream_missing={"force_torque": torch.tensor([[True]]),
                                     "proprio": torch.tensor([[False]])},
                     instruction=[INSTR])
    with torch.no_grad():
        p.vector_missing["force_torque"].fill_(3.0)
        a_missing = p.stage_forward("fast", fi)
        fi.stream_missing["force_torque"] = torch.tensor([[False]])
        a_zero = p.stage_forward("fast", fi)
    assert not torch.equal(a_missing, a_zero)


def test_fusion_token_pool_shrinks_the_slow_output_but_not_the_keypoint_grid(tiny_clip_dir):
    from mrest.models.keypoint import pooled_token_count

    full = make_policy(tiny_clip_dir, target_token=True).eval()
    pooled = make_policy(tiny_clip_dir, target_token=True, fusion_token_pool=2).eval()
    n = full.backbone.num_tokens
    assert pooled_token_count(n, 2) < n
    si = StageInputs(streams={"third_person_rgb": torch.zeros(2, 1, 24, 24, 3,
                                                              dtype=torch.uint8)},
                     stream_missing={"third_person_rgb": torch.tensor([[True], [False]])},
                     instruction=[INSTR, INSTR])
    with torch.no_grad():
        a, b = full.stage_forward("slow", si), pooled.stage_forward("slow", si)
    assert a.shape[1] == n + 1 and b.shape[1] == pooled_token_count(n, 2) + 1
    assert torch.equal(b[0], pooled.slow_missing[0])
    # same weights (same seed): the keypoint token read the full grid in both
    torch.testing.assert_close(a[1, -1], b[1, -1])


def test_frozen_vlm_is_bit_identical_after_training_steps(tiny_clip_dir):
    p = make_policy(tiny_clip_dir)
    batch = random_train_batch(INSTR)
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 4),
                      "action": batch.action.numpy()}, action="action")
    assert p.normalizer.discrete_gripper == 3
    before = {k: v.clone() for k, v in p.backbone.state_dict().items()}
    head_before = p.head.mlp[0].weight.clone()
    trainable = p.trainable_parameters()
    assert not any(t is q for t in trainable for q in p.backbone.parameters())
    assert all(not q.requires_grad for q in p.backbone.parameters())
    opt = torch.optim.AdamW(trainable, lr=1e-2, weight_decay=0.01)
    p.train()
    assert not p.backbone.training and p.wrist.training
    for _ in range(3):
        loss, info = p(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert {"loss", "loss_mse", "loss_gripper"} <= set(info)
    for k, v in p.backbone.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert not torch.equal(head_before, p.head.mlp[0].weight)


def test_finetune_switch_trains_the_backbone(tiny_clip_dir):
    p = make_policy(tiny_clip_dir, finetune=True)
    n_backbone = sum(1 for _ in p.backbone.parameters())
    assert len(p.trainable_parameters()) >= n_backbone
    p.train()
    assert p.backbone.training
    loss, _ = p(random_train_batch(INSTR))
    loss.backward()
    assert any(q.grad is not None and q.grad.abs().sum() > 0
               for q in p.backbone.vision.parameters())


def test_a_finetuned_backbone_learns_at_its_own_fraction_of_the_rate(tiny_clip_dir):
    from mrest.configs import Config
    from mrest.train.loop import finetuned_backbone
    from mrest.train.optim import make_optimizer

    p = make_policy(tiny_clip_dir, finetune=True)
    cfg = Config()
    cfg.vlm.finetune = True
    backbone = finetuned_backbone(cfg, p)
    assert {id(q) for q in backbone} == {id(q) for q in p.backbone.parameters()}
    opt = make_optimizer(p.trainable_parameters(), 1e-3, 0.01, scaled=backbone, lr_scale=0.1)
    rates = {id(q): g["lr"] for g in opt.param_groups for q in g["params"]}
    assert all(rates[id(q)] == pytest.approx(1e-4) for q in p.backbone.parameters())
    assert {rates[id(q)] for q in p.head.parameters()} == {1e-3}
    cfg.vlm.finetune = False
    assert finetuned_backbone(cfg, p) == []


def test_discrete_gripper_action_in_env_units(tiny_clip_dir):
    p = make_policy(tiny_clip_dir).eval()
    acts = np.concatenate([np.random.randn(40, 3), np.sign(np.random.randn(40, 1))], 1)
    p.normalizer.fit({"force_torque": np.random.randn(40, 6), "proprio": np.random.randn(40, 4),
                      "action": acts}, action="action")
    raw = torch.tensor([[0.0, 1.0, -1.0, 2.5], [0.0, 0.0, 0.0, -0.1]])
    a = p.to_action(raw)
    assert a[0, 3] == 1.0 and a[1, 3] == -1.0
    mean = torch.tensor(acts[:, :3].mean(0), dtype=torch.float32)
    torch.testing.assert_close(a[1, :3], mean)


@pytest.mark.parametrize("fast_text", [False, True])
def test_fast_text_lets_the_head_tell_tasks_apart_before_the_mid_output(tiny_clip_dir, fast_text):
    """With the mid output still missing (an episode's first ticks) only ``fast_text`` lets
    the instruction reach the action."""
    p = make_policy(tiny_clip_dir, fast_text=fast_text).eval()
    with torch.no_grad():
        for prm in p.fast_text.parameters() if fast_text else ():
            prm.normal_(0.0, 0.5)  # an untrained zero-ish map would hide the dependence
    _, data = fake_episode(p.streams, seconds=0.2)
    fast = next(s for s in p.stages if s.name == "fast")
    actions = []
    for instruction in ("push the red block to the left", "pick up the blue cup"):
        fi = inputs_from(data, {s: (0,) * fast.window(s) for s in fast.streams})
        fi.instruction = [instruction]
        fi.upstream["mid"] = None
        fi.upstream_missing["mid"] = torch.tensor([True])
        with torch.no_grad():
            actions.append(p.stage_forward("fast", fi))
    assert torch.equal(actions[0], actions[1]) != fast_text


def fast_inputs_without_mid(p) -> StageInputs:
    """One fast-stage input row of a fake episode's first samples, before any mid output."""
    _, data = fake_episode(p.streams, seconds=0.2)
    fast = next(s for s in p.stages if s.name == "fast")
    fi = inputs_from(data, {s: (0,) * fast.window(s) for s in fast.streams})
    fi.upstream["mid"], fi.upstream_missing["mid"] = None, torch.tensor([True])
    return fi


def test_a_chunking_head_predicts_the_next_actions_and_learns_from_masked_labels(tiny_clip_dir):
    p = make_policy(tiny_clip_dir, action_chunk=3)
    batch = random_train_batch(INSTR)
    acts = batch.action.numpy()
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 4),
                      "action": acts}, action="action")
    blend = p.chunk_blend
    assert blend is not None and blend.horizon == 3
    assert blend.step_ns == p.streams["action"].period_ns and blend.discrete[0][0] == 3
    # labels (Bf, H, A); the last row's chunk runs past its episode's end
    batch.action = torch.stack([batch.action, batch.action.roll(1, 0), batch.action], 1)
    batch.action_valid = torch.ones(6, 3, dtype=torch.bool)
    batch.action_valid[-1, 1:] = False
    p.train()
    loss, info = p(batch)
    assert torch.isfinite(loss) and "loss_gripper" in info
    # a label outside the episode must not change the loss (eval mode: no random augmentation)
    p.eval()
    with torch.no_grad():
        a = p(batch)[0]
        batch.action[-1, 2, :3] += 100.0
        b = p(batch)[0]
        batch.action[-2, 1, :3] += 100.0  # ... but one inside it does
        c = p(batch)[0]
    assert torch.allclose(a, b) and not torch.allclose(a, c)
    fi = fast_inputs_without_mid(p)
    with torch.no_grad():
        chunk = p.stage_forward("fast", fi)
    assert chunk.shape == (1, 3, 4) and set(chunk[0, :, 3].tolist()) <= {-1.0, 1.0}


def test_a_target_relative_policy_turns_its_position_command_into_the_suites_move(
        tiny_clip_dir):
    from mrest.streams import TargetLead

    lead = TargetLead("proprio", (1, 2, 3), (0, 1, 2), 0.04)
    p = make_policy(tiny_clip_dir, target_lead=lead).eval()
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 1),
                      "action": np.random.randn(50, 4)}, action="action")
    assert p.vector_dims["proprio"] == [0]  # the network never reads the lead
    fi = fast_inputs_without_mid(p)
    with torch.no_grad():
        a = p.stage_forward("fast", fi)
        fi.streams["proprio"][0, -1, 1:4] += torch.tensor([0.01, -0.02, 0.03])
        b = p.stage_forward("fast", fi)
        fi.stream_missing["proprio"] = torch.tensor([[True]])
        c = p.stage_forward("fast", fi)
        raw = p.fast_raw(fi, None, torch.tensor([True]))
    # a larger observed lead means a smaller move for the same position command
    torch.testing.assert_close(b[0, :3] - a[0, :3], torch.tensor([-0.01, 0.02, -0.03]))
    # no proprio yet: the target is the hand, the move is the position command itself
    torch.testing.assert_close(c[0, :3], p.normalizer.unnormalize("action", raw)[0, :3])
    from dataclasses import replace

    with pytest.raises(ValueError, match="target_lead"):  # a suite without the metadata
        MResTPolicy(replace(tiny_policy_cfg(), target_relative=True), p.streams, p.stages,
                    p.backbone)


def test_target_relative_labels_convert_back_to_the_recorded_moves():
    from mrest.streams import TargetLead
    from mrest.train.data import target_relative_actions

    lead = TargetLead("proprio", (4, 5, 6), (0, 1, 2), 0.04)
    rng = np.random.default_rng(0)
    proprio_t = np.arange(0, 100, 4, dtype=np.int64)
    proprio = rng.normal(0, 0.01, (len(proprio_t), 7)).astype(np.float32)
    action_t = np.array([-1, 0, 13, 26, 40, 99], dtype=np.int64)
    action = rng.normal(0, 0.003, (len(action_t), 4)).astype(np.float32)
    rel = target_relative_actions(action, action_t, proprio, proprio_t, lead)
    j = np.searchsorted(proprio_t, action_t, side="right") - 1
    seen = np.where((j >= 0)[:, None], proprio[np.clip(j, 0, None), 4:7], 0.0)
    np.testing.assert_allclose(rel[:, :3] - seen, action[:, :3], atol=1e-7)
    np.testing.assert_array_equal(rel[:, 3], action[:, 3])  # the gripper is untouched
    far = target_relative_actions(action + [1.0, 0, 0, 0], action_t, proprio, proprio_t, lead)
    assert np.all(far[:, 0] == 0.04)  # clipped to the suite's lead limit


def test_l1_action_loss_is_the_mean_absolute_error_of_normalised_actions(tiny_clip_dir):
    p = make_policy(tiny_clip_dir)
    batch = random_train_batch(INSTR)
    p.normalizer.fit({"force_torque": np.random.randn(50, 6), "proprio": np.random.randn(50, 4),
                      "action": batch.action.numpy()}, action="action")
    raw = torch.randn(batch.action.shape[0], p.horizon * p.action_dim)
    p.action_loss = "l1"
    _, info = p.bc_loss(raw, batch.action)
    target = p.normalizer.normalize(p.action_stream, batch.action.float())
    cont = [i for i in range(p.action_dim) if i != p.normalizer.discrete_gripper]
    expected = (raw[:, cont] - target[:, cont]).abs().mean()
    assert "loss_mse" not in info
    assert info["loss_l1"] == pytest.approx(float(expected), rel=1e-5)
