"""Rate-aware batches: distinct mid/slow ticks computed once, rows wired to the right ticks."""

from __future__ import annotations

import pytest
import torch

from mrest.configs import apply_overrides, preset
from mrest.data.store import Dataset
from mrest.data.synthetic import synthetic_stages
from mrest.models.factory import policy_stages
from mrest.stage_chain import StageChainError, resolve_chain, suite_chain
from mrest.streams import StreamKind
from mrest.train.data import TrainData

DEFAULT_STAGES = synthetic_stages()


def test_grouped_batches_share_mid_rows(dataset):
    ds = Dataset.open(dataset)
    td = TrainData(ds, DEFAULT_STAGES)
    idx = td.epoch_batches(0, 16, grouped=True, seed=0)[0]
    b = td.make_batch(idx)
    fast, mid, slow = b.inputs["fast"], b.inputs["mid"], b.inputs["slow"]
    bf, bm, bs = len(fast.instruction), len(mid.instruction), len(slow.instruction)
    assert 12 <= bf <= 16 and bm < bf and bs <= bm
    items = td.sampler.__getitems__(idx)
    for i, it in enumerate(items):  # every control tick reads its own mid and slow tick
        m = int(b.rows["fast"][i])
        mid_item = items[[j for j, x in enumerate(items)
                          if (x["episode"], x["stages"]["mid"]["tick"]) ==
                          (it["episode"], it["stages"]["mid"]["tick"])][0]]
        assert torch.equal(mid.streams["wrist_rgb"][m],
                           torch.from_numpy(ds.read(it["episode"], "wrist_rgb",
                                                    mid_item["stages"]["mid"]["stream_idx"]
                                                    ["wrist_rgb"])))
        s = int(b.rows["mid"][m])
        want = ds.read(it["episode"], "third_person_rgb",
                       it["stages"]["slow"]["stream_idx"]["third_person_rgb"])
        assert torch.equal(slow.streams["third_person_rgb"][s], torch.from_numpy(want))
        a = ds.read(it["episode"], "action", it["action_idx"])
        assert torch.equal(b.action[i], torch.from_numpy(a))
    naive = td.make_batch(idx, dedupe=False)
    assert len(naive.inputs["mid"].instruction) == len(naive.inputs["slow"].instruction) == bf


def test_epoch_batches_deterministic_and_cover_all(dataset):
    td = TrainData(Dataset.open(dataset), DEFAULT_STAGES)
    a = td.epoch_batches(2, 8, grouped=True, seed=1)
    assert a == td.epoch_batches(2, 8, grouped=True, seed=1)
    assert a != td.epoch_batches(3, 8, grouped=True, seed=1)
    assert sorted(i for b in a for i in b) == sorted(i for g in td.groups for i in g)
    assert len(td.epoch_batches(0, 8, grouped=False, seed=0, steps=50)) == 50


def test_suite_chain_from_metadata_and_windows(dataset):
    ds = Dataset.open(dataset)
    custom = [{"name": "s", "rate_hz": 2.0, "streams": ["third_person_rgb"]},
              {"name": "m", "rate_hz": 10.0, "streams": ["wrist_rgb"], "upstream": ["s"]},
              {"name": "f", "rate_hz": 50.0, "streams": ["force_torque", "proprio"],
               "upstream": ["m"]}]
    st = suite_chain({"default_stages": custom}, ds.streams)
    assert [s.name for s in st] == ["s", "m", "f"] and st[0].rate_hz == 2.0
    assert suite_chain(ds.suite, ds.streams) == DEFAULT_STAGES
    with pytest.raises(StageChainError, match="records no stage chain"):
        suite_chain({"name": "old"}, ds.streams)
    w = resolve_chain(st, ds.streams, windows={StreamKind.FORCE_TORQUE: 4})
    assert w[-1].window("force_torque") == 4 and w[-1].window("proprio") == 1
    td = TrainData(ds, w)
    b = td.make_batch(td.epoch_batches(0, 4, True, 0)[0])
    assert b.inputs["f"].streams["force_torque"].shape[1:] == (4, 6)
    w2 = resolve_chain(st, ds.streams, windows={StreamKind.PROPRIO: 3})  # recent motion
    assert w2[-1].window("force_torque") == 1 and w2[-1].window("proprio") == 3
    b2 = TrainData(ds, w2).make_batch(td.epoch_batches(0, 4, True, 0)[0])
    assert b2.inputs["f"].streams["proprio"].shape[1:] == (3, ds.streams["proprio"].shape[0])


def test_config_edits_the_suite_chain(dataset):
    ds = Dataset.open(dataset)
    cfg = apply_overrides(preset("cpu"), ["stages.rate_hz.mid=10", "stages.latency_ms=slow:50",
                                          "policy.ft_window=3"])
    st = policy_stages(cfg, ds.suite, ds.streams)
    assert [(s.name, s.rate_hz) for s in st] == [("slow", 5.0), ("mid", 10.0), ("fast", 75.0)]
    assert st[0].latency_s == pytest.approx(0.05) and st[-1].window("force_torque") == 3
    single = policy_stages(apply_overrides(preset("cpu"), ["stages.single_rate_hz=5"]),
                           ds.suite, ds.streams)
    assert {s.rate_hz for s in single} == {5.0}
    no_wrist = policy_stages(apply_overrides(preset("cpu"), ["stages.drop_streams=wrist_rgb"]),
                             ds.suite, ds.streams)
    assert [(s.name, s.upstream) for s in no_wrist] == [("slow", ()), ("fast", ("slow",))]
    no_tp = policy_stages(apply_overrides(preset("cpu"),
                                          ["stages.drop_streams=third_person_rgb"]),
                          ds.suite, ds.streams)
    assert [(s.name, s.upstream) for s in no_tp] == [("mid", ()), ("fast", ("mid",))]
    no_ft = policy_stages(apply_overrides(preset("cpu"), ["stages.drop_streams=force_torque"]),
                          ds.suite, ds.streams)
    assert no_ft[-1].streams == ("proprio",)
    for bad, match in (("stages.rate_hz.wrist=5", "no stage"),
                       ("stages.drop_streams=depth", "no stage reads")):
        with pytest.raises(StageChainError, match=match):
            policy_stages(apply_overrides(preset("cpu"), [bad]), ds.suite, ds.streams)
    with pytest.raises(ValueError, match="stages.rate_hz"):
        apply_overrides(preset("cpu"), ["stages.rate_hz.mid=0"])


def test_batches_of_a_two_stage_chain(dataset):
    ds = Dataset.open(dataset)
    chain = resolve_chain(DEFAULT_STAGES, ds.streams, drop_streams=("wrist_rgb",))
    td = TrainData(ds, chain)
    b = td.make_batch(td.epoch_batches(0, 16, True, 0)[0])
    assert set(b.inputs) == {"slow", "fast"} and set(b.rows) == {"fast"}
    assert len(b.inputs["slow"].instruction) < len(b.inputs["fast"].instruction)
    assert b.wrist_offset is None
