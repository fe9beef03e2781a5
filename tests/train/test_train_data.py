"""Rate-aware batches: distinct mid/slow ticks computed once, rows wired to the right ticks."""

from __future__ import annotations

import torch

from mrest.data.store import Dataset
from mrest.models.factory import DEFAULT_STAGES, suite_stages, with_ft_window
from mrest.train.data import TrainData


def test_grouped_batches_share_mid_rows(dataset):
    ds = Dataset.open(dataset)
    td = TrainData(ds, DEFAULT_STAGES)
    idx = td.epoch_batches(0, 16, grouped=True, seed=0)[0]
    b = td.make_batch(idx, "third_person_rgb")
    bf, bm, bs = len(b.fast.instruction), len(b.mid.instruction), len(b.slow.instruction)
    assert 12 <= bf <= 16 and bm < bf and bs <= bm
    items = td.sampler.__getitems__(idx)
    for i, it in enumerate(items):  # every control tick reads its own mid and slow tick
        m = int(b.fast_to_mid[i])
        mid_item = items[[j for j, x in enumerate(items)
                          if (x["episode"], x["stages"]["mid"]["tick"]) ==
                          (it["episode"], it["stages"]["mid"]["tick"])][0]]
        assert torch.equal(b.mid.streams["wrist_rgb"][m],
                           torch.from_numpy(ds.read(it["episode"], "wrist_rgb",
                                                    mid_item["stages"]["mid"]["stream_idx"]
                                                    ["wrist_rgb"])))
        s = int(b.mid_to_slow[m])
        want = ds.read(it["episode"], "third_person_rgb",
                       it["stages"]["slow"]["stream_idx"]["third_person_rgb"])
        assert torch.equal(b.slow.streams["third_person_rgb"][s], torch.from_numpy(want))
        a = ds.read(it["episode"], "action", it["action_idx"])
        assert torch.equal(b.action[i], torch.from_numpy(a))
    naive = td.make_batch(idx, "third_person_rgb", dedupe=False)
    assert len(naive.mid.instruction) == len(naive.slow.instruction) == bf


def test_epoch_batches_deterministic_and_cover_all(dataset):
    td = TrainData(Dataset.open(dataset), DEFAULT_STAGES)
    a = td.epoch_batches(2, 8, grouped=True, seed=1)
    assert a == td.epoch_batches(2, 8, grouped=True, seed=1)
    assert a != td.epoch_batches(3, 8, grouped=True, seed=1)
    assert sorted(i for b in a for i in b) == sorted(i for g in td.groups for i in g)
    assert len(td.epoch_batches(0, 8, grouped=False, seed=0, steps=50)) == 50


def test_suite_stages_from_metadata_and_ft_window(dataset):
    ds = Dataset.open(dataset)
    custom = [{"name": "s", "rate_hz": 2.0, "streams": ["third_person_rgb"]},
              {"name": "m", "rate_hz": 10.0, "streams": ["wrist_rgb"], "upstream": ["s"]},
              {"name": "f", "rate_hz": 50.0, "streams": ["force_torque", "proprio"],
               "upstream": ["m"]}]
    st = suite_stages({"default_stages": custom}, ds.streams)
    assert [s.name for s in st] == ["s", "m", "f"] and st[0].rate_hz == 2.0
    assert suite_stages(ds.suite, ds.streams) == DEFAULT_STAGES
    w = with_ft_window(st, ds.streams, 4)
    assert w[-1].window("force_torque") == 4 and w[-1].window("proprio") == 1
    td = TrainData(ds, w)
    b = td.make_batch(td.epoch_batches(0, 4, True, 0)[0], "third_person_rgb")
    assert b.fast.streams["force_torque"].shape[1:] == (4, 6)
    w2 = with_ft_window(st, ds.streams, 1, proprio_k=3)  # the hand's recent motion
    assert w2[-1].window("force_torque") == 1 and w2[-1].window("proprio") == 3
    b2 = TrainData(ds, w2).make_batch(td.epoch_batches(0, 4, True, 0)[0], "third_person_rgb")
    assert b2.fast.streams["proprio"].shape[1:] == (3, ds.streams["proprio"].shape[0])
    assert with_ft_window(st, ds.streams, 1) is st
