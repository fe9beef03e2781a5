"""The runtime's stepper is the schedule rule's incremental implementation (simulated evaluation
drives it on a virtual clock, ``mrest run`` on the wall clock): on random multi-rate scenarios
it must read exactly what the vectorised face (``schedule_episode``, the dataset sampler) picks."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings

from mrest.policy_api import StageInputs
from mrest.runtime.stepper import VirtualClockRunner
from mrest.schedule import schedule_episode, tick_times_ns
from mrest.streams import StageSpec, StreamKind, StreamSpec
from schedule_scenarios import scenario


class NullPolicy:
    """Every stage returns one number: only what it reads is under test."""

    def __init__(self, stages: tuple[StageSpec, ...], streams: dict[str, StreamSpec]):
        self.stages, self.streams = stages, streams

    def stage_forward(self, stage: str, inputs: StageInputs) -> torch.Tensor:
        return torch.zeros(1, 1)

    def reset(self) -> None:
        pass


@settings(max_examples=40, deadline=None)
@given(scenario())
def test_stepper_reads_what_the_vectorised_face_picks(sc):
    stages, times, t_end = sc
    # a generous nominal rate: the ring buffers then hold every sample of the scenario
    specs = {s: StreamSpec(s, StreamKind.PROPRIO, (1,), "float32", 1000.0) for s in times}
    runner = VirtualClockRunner(NullPolicy(stages, specs), specs)
    instants = sorted({int(t) for ts in times.values() for t in ts if t <= t_end}
                      | {int(t) for st in stages for t in tick_times_ns(st.rate_hz, t_end)})
    cursor = dict.fromkeys(times, 0)
    for t in instants:
        for s, ts in times.items():  # every sample captured at t, before the ticks at t
            while cursor[s] < len(ts) and int(ts[cursor[s]]) == t:
                assert runner.observe(s, t, np.zeros(1, np.float32))
                cursor[s] += 1
        runner.step_until(t)
    picks = schedule_episode(stages, times, t_end)
    seen = {s.name: 0 for s in stages}
    for rec in runner.records:
        p, k = picks[rec.stage], seen[rec.stage]
        assert rec.k == k and rec.tick_ns == p.tick_ns[k]
        for s, idx in rec.stream_idx.items():
            assert list(idx) == p.stream_idx[s][k].tolist()
            assert rec.stream_staleness_ns[s] == p.stream_staleness_ns[s][k]
        for up, uk in rec.upstream_tick.items():
            assert uk == p.upstream_tick[up][k]
            assert rec.upstream_staleness_ns[up] == p.upstream_staleness_ns[up][k]
        seen[rec.stage] += 1
    assert seen == {name: len(p) for name, p in picks.stages.items()}
