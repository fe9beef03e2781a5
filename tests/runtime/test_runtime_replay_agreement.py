"""Issue 6, item 6: one recorded episode replayed through the runtime on the virtual clock picks
the same sample of every stream at every tick as the dataset sampler and as
``mrest.schedule.schedule_episode`` -- and feeds the policy exactly the bytes the sampler loads.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from staged_convnet import StagedConvNet

from mrest.data.sampler import MultiRateSampler
from mrest.data.store import Dataset
from mrest.data.synthetic import synthetic_stages, write_synthetic_dataset
from mrest.runtime.stepper import TickRecord, VirtualClockRunner

torch.set_num_threads(1)


class RecordingPolicy(StagedConvNet):
    """A real conv-net policy that also keeps a copy of every input window it was given."""

    def __init__(self, ds: Dataset, stages):
        super().__init__(streams=dict(ds.streams), stages=stages, action_dim=7)
        self.seen: dict[str, list[dict[str, np.ndarray]]] = {s.name: [] for s in stages}

    def stage_forward(self, stage, inputs):
        self.seen[stage].append({s: x[0].numpy().copy() for s, x in inputs.streams.items()})
        return super().stage_forward(stage, inputs)


def replay_episode(ds: Dataset, ep: int, runner: VirtualClockRunner) -> None:
    """Feed every recorded sample at its capture time; step at every control tick."""
    from mrest.schedule import tick_times_ns

    streams = {s for st in runner.stages for s in st.streams}
    events = sorted((int(t), s, i) for s in streams for i, t in enumerate(ds.times(ep, s)))
    data = {s: ds.read(ep, s) for s in streams}
    e = 0
    for t in tick_times_ns(runner.stages[-1].rate_hz, ds.episodes[ep].t_end_ns):
        while e < len(events) and events[e][0] <= t:
            _, s, i = events[e]
            assert runner.observe(s, events[e][0], data[s][i])
            e += 1
        runner.step_until(int(t))
    runner.step_until(ds.episodes[ep].t_end_ns)  # slower stages may tick after the last action


@pytest.mark.parametrize("latency", [(0.0, 0.0, 0.0), (0.15, 0.03, 0.004)])
def test_runtime_replay_matches_sampler_and_schedule(tmp_path, latency) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=1.5, drop_prob=0.1,
                                   seed=3)
    ds = Dataset.open(path)
    stages = synthetic_stages(latency_s=latency)
    if latency[0] > 0:  # and a force-torque window of the last 3 samples
        stages = (*stages[:2], replace(stages[2], history={"force_torque": 3}))
    sampler = MultiRateSampler(ds, stages, load=True)
    ep = 1
    policy = RecordingPolicy(ds, stages)
    runner = VirtualClockRunner(policy, ds.streams, instruction=ds.episodes[ep].instruction)
    replay_episode(ds, ep, runner)

    recs = {st.name: runner.records_of(st.name) for st in stages}
    # 1. Every tick of every stage picks what schedule_episode picks.
    sched = sampler.episode_schedule(ep)
    for st in stages:
        picks = sched[st.name]
        assert [r.tick_ns for r in recs[st.name]] == picks.tick_ns.tolist()
        for s in st.streams:
            assert [list(r.stream_idx[s]) for r in recs[st.name]] == \
                picks.stream_idx[s].tolist()
        for up in st.upstream:
            assert [r.upstream_tick[up] for r in recs[st.name]] == \
                picks.upstream_tick[up].tolist()

    # 2. Every control tick sees, through the chain, what the sampler's item holds.
    items = [sampler[i] for i in range(len(sampler)) if sampler.locate(i)[0] == ep]
    fast = recs[stages[-1].name]
    assert len(items) == len(fast)
    for item, rec in zip(items, fast, strict=True):
        chain = _resolve(rec, recs, stages)
        for st in stages:
            want = item["stages"][st.name]
            got = chain[st.name]
            assert want["tick"] == (got.k if got is not None else -1)
            for s in st.streams:
                got_idx = got.stream_idx[s] if got is not None else (-1,) * st.window(s)
                assert list(want["stream_idx"][s]) == list(got_idx), (st.name, s)
                if got is not None:  # the bytes the policy was fed are the sampler's bytes
                    fed = policy.seen[st.name][got.k][s]
                    assert np.array_equal(fed, want["streams"][s]), (st.name, s)


def _resolve(rec: TickRecord, recs: dict[str, list[TickRecord]], stages
             ) -> dict[str, TickRecord | None]:
    """Follow a control tick's upstream links back through the chain."""
    out: dict[str, TickRecord | None] = {rec.stage: rec}
    for st in reversed(stages):
        r = out.get(st.name)
        for up in st.upstream:
            k = r.upstream_tick[up] if r is not None else -1
            out[up] = recs[up][k] if k >= 0 else None
    return out
