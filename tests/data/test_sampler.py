"""The sampler picks, per control tick, exactly what the schedule rule says along the chain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mrest.data.sampler import (
    MultiRateSampler,
    RateGroupedBatchSampler,
    collate_multirate,
    rate_grouped_batches,
)
from mrest.data.store import Dataset
from mrest.data.synthetic import synthetic_stages, write_synthetic_dataset
from mrest.streams import StageSpec
from schedule_reference import IncrementalSchedule

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ds_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("s") / "ds", episodes=3, seconds=1.0,
                                   image_hw=(8, 8), drop_prob=0.1, seed=1,
                                   splits=("train", "train", "val"))


def _stages(latency: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[StageSpec, ...]:
    slow, mid, fast = synthetic_stages(latency_s=latency)
    return (slow, mid, StageSpec(fast.name, fast.rate_hz, fast.streams, fast.upstream,
                                 fast.latency_s, history={"force_torque": 3}))


@pytest.mark.parametrize("latency", [(0.0, 0.0, 0.0), (0.15, 0.03, 0.0)])
def test_items_agree_with_incremental_face_along_the_chain(ds_path: Path, latency) -> None:
    stages = _stages(latency)
    smp = MultiRateSampler(ds_path, stages)
    ds = smp.ds
    assert len(smp) == sum(76 for _ in ds.episodes)  # 75 Hz over [0, 1 s] -> 76 ticks
    for ep in range(len(ds)):
        times = {s: ds.times(ep, s) for st in stages for s in st.streams}
        picks = IncrementalSchedule(stages).run_until(ds.episodes[ep].t_end_ns, times)
        by_stage: dict[str, list] = {st.name: [] for st in stages}
        for p in picks:
            by_stage[p.stage].append(p)
        for k, fast in enumerate(by_stage["fast"]):
            item = smp[ep * 76 + k]
            assert (item["episode"], item["tick"], item["t_ns"]) == (ep, k, fast.tick_ns)
            chain = {"fast": fast}
            m = fast.upstream_tick["mid"]
            chain["mid"] = by_stage["mid"][m] if m >= 0 else None
            s = chain["mid"].upstream_tick["slow"] if chain["mid"] else -1
            chain["slow"] = by_stage["slow"][s] if s >= 0 else None
            for st in stages:
                got, want = item["stages"][st.name], chain[st.name]
                assert got["missing"] == (want is None)
                for stream in st.streams:
                    if want is None:
                        assert got["stream_missing"][stream].all()
                        continue
                    assert tuple(got["stream_idx"][stream]) == want.stream_idx[stream]
                    assert got["staleness_ns"][stream] == want.stream_staleness_ns[stream]
                    last = want.stream_idx[stream][-1]
                    if last >= 0:
                        assert got["age_ns"][stream] == fast.tick_ns - times[stream][last]


def test_latency_makes_upstream_missing_at_the_start(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages((0.15, 0.03, 0.0)))
    first = smp[0]["stages"]
    assert first["mid"]["missing"] and first["slow"]["missing"]
    assert first["fast"]["upstream_missing"] == {"mid": True}
    # mid tick 0 (t=0) is available from 30 ms: fast tick 3 (40 ms) is the first to see it
    assert smp[2]["stages"]["mid"]["missing"] and not smp[3]["stages"]["mid"]["missing"]


def test_loaded_arrays_are_the_picked_samples(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages(), load=True)
    for i in range(0, len(smp), 7):
        it = smp[i]
        for name, d in it["stages"].items():
            for s, idx in d["stream_idx"].items():
                x = d["streams"][s]
                assert x.shape[0] == idx.shape[0]
                for w, j in enumerate(idx):
                    if j < 0:
                        assert not x[w].any(), (name, s)
                    elif x.ndim == 4:   # image: pixel [0,0,0] encodes the sample index
                        assert x[w, 0, 0, 0] == j % 256 and x[w, 0, 0, 1] == it["episode"]
                    else:               # vector: element 1 is the sample index
                        assert x[w, 1] == j and x[w, 2] == it["episode"]
        # actions are recorded on the 75 Hz control ticks themselves
        assert it["action_idx"] == it["tick"] and it["action"][1] == it["tick"]


def test_split_filter_and_collate_shapes(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages(), split="val", load=True)
    assert smp.episodes == [2] and len(smp) == 76
    batch = collate_multirate(smp.__getitems__([0, 5, 40]))
    fast, mid = batch.inputs["fast"], batch.inputs["mid"]
    assert fast.streams["force_torque"].shape == (3, 3, 6)
    assert fast.streams["force_torque"].dtype == torch.float32
    assert mid.streams["wrist_rgb"].shape == (3, 1, 8, 8, 3)
    assert mid.streams["wrist_rgb"].dtype == torch.uint8
    assert fast.stream_missing["force_torque"].shape == (3, 3)
    assert fast.upstream_missing["mid"].shape == (3,)
    assert batch.action is not None and batch.action.shape == (3, 7)
    assert batch.episode.tolist() == [2, 2, 2] and batch.tick.tolist() == [0, 5, 40]
    assert fast.instruction == [Dataset.open(ds_path).episodes[2].instruction] * 3


def test_groups_share_one_mid_tick_and_partition_items(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages())
    groups = smp.groups()
    assert sorted(np.concatenate(groups).tolist()) == list(range(len(smp)))
    sizes = [len(g) for g in groups]
    assert max(sizes) <= 4 and np.mean(sizes) == pytest.approx(75 / 20, rel=0.1)
    for g in groups:
        keys = {(smp[int(i)]["episode"], smp[int(i)]["stages"]["mid"]["tick"]) for i in g}
        assert len(keys) == 1


def test_grouped_batches_are_whole_groups_and_seeded(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages())
    bs = RateGroupedBatchSampler(smp, batch_size=8, seed=3)
    first = list(bs)
    assert sorted(i for b in first for i in b) == list(range(len(smp)))
    assert all(len(b) <= 8 for b in first)
    group_of = {int(i): gi for gi, g in enumerate(smp.groups()) for i in g}
    for b in first:  # a group is never split across batches (groups are <= 8 here)
        for gi in {group_of[i] for i in b}:
            assert set(smp.groups()[gi].tolist()) <= set(b)
    assert list(bs) == first
    bs.set_epoch(1)
    assert list(bs) != first
    assert rate_grouped_batches([np.arange(10)], 4, shuffle=False) == [[0, 1, 2, 3], [4, 5, 6, 7],
                                                                      [8, 9]]


def test_dataloader_with_grouped_batches_and_a_worker(ds_path: Path) -> None:
    smp = MultiRateSampler(ds_path, _stages(), load=True)
    loader = torch.utils.data.DataLoader(smp, batch_sampler=RateGroupedBatchSampler(smp, 16),
                                         collate_fn=collate_multirate, num_workers=1)
    n = 0
    for batch in loader:
        n += batch.tick.shape[0]
        assert batch.inputs["slow"].streams["third_person_rgb"].shape[1:] == (1, 8, 8, 3)
    assert n == len(smp)


def test_zero_sample_stream_is_all_missing(tmp_path: Path) -> None:
    from mrest.data.store import DatasetWriter
    from mrest.data.synthetic import synthetic_streams

    specs = synthetic_streams((4, 4))
    with DatasetWriter.create(tmp_path / "ds", specs, suite={}, durable=False) as w, \
            w.episode("no wrist camera", "train", "t") as ep:
        ep.add("third_person_rgb", 0, np.zeros((4, 4, 3), np.uint8))
        ep.add_many("force_torque", np.arange(5) * 4_000_000, np.ones((5, 6), np.float32))
        ep.add_many("proprio", np.arange(5) * 4_000_000, np.ones((5, 8), np.float32))
        ep.commit(t_end_ns=20_000_000)
    smp = MultiRateSampler(tmp_path / "ds", synthetic_stages(), load=True)
    assert len(smp) == 2  # 75 Hz ticks at 0 and 13.3 ms
    for i in range(2):
        it = smp[i]
        assert it["stages"]["mid"]["stream_missing"]["wrist_rgb"].all()
        assert not it["stages"]["mid"]["streams"]["wrist_rgb"].any()
        assert it["action_missing"] and not it["action"].any()
        assert not it["stages"]["slow"]["stream_missing"]["third_person_rgb"].any()
