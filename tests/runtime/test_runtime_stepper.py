"""The virtual-clock driver applies exactly the schedule rule of ``mrest.schedule``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from staged_convnet import StagedConvNet, coarse_like_streams, default_stages

from mrest.runtime.stepper import VirtualClockRunner
from mrest.schedule import schedule_episode
from mrest.streams import NS_PER_S

torch.set_num_threads(1)


def jittered_times(rate_hz: float, t_end_ns: int, seed: int, start_ns: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    period = NS_PER_S / rate_hz
    n = int(t_end_ns / period) + 1
    t = np.arange(n) * period + rng.uniform(-0.4, 0.4, n) * period
    keep = rng.uniform(size=n) > 0.1  # dropped frames
    t = np.sort(np.maximum(t, 0).astype(np.int64)[keep])
    return t[t >= start_ns]


def random_sample(spec, rng: np.random.Generator) -> np.ndarray:
    if spec.dtype == "uint8":
        return rng.integers(0, 256, spec.shape, dtype=np.uint8)
    return rng.standard_normal(spec.shape).astype(np.float32)


def replay(runner: VirtualClockRunner, times: dict[str, np.ndarray], t_end_ns: int,
           control_hz: float = 75.0) -> list[np.ndarray | None]:
    """Drive the runner as simulated evaluation would: observe, then step, per control tick."""
    rng = np.random.default_rng(0)
    specs = coarse_like_streams()
    events = sorted((int(t), s) for s, ts in times.items() for t in ts)
    actions, e = [], 0
    for tick in range(int(t_end_ns * control_hz / NS_PER_S) + 1):
        t = round(tick * NS_PER_S / control_hz)
        while e < len(events) and events[e][0] <= t:
            runner.observe(events[e][1], events[e][0], random_sample(specs[events[e][1]], rng))
            e += 1
        actions.append(runner.step_until(t))
    return actions


@pytest.mark.parametrize("latency", [None, {"slow": 0.13, "mid": 0.04, "fast": 0.006}])
def test_virtual_runner_picks_what_schedule_episode_picks(latency) -> None:
    t_end = 2 * NS_PER_S
    times = {
        "third_person_rgb": jittered_times(30, t_end, 1, start_ns=90_000_000),
        "wrist_rgb": jittered_times(30, t_end, 2),
        "force_torque": jittered_times(250, t_end, 3),
        "proprio": jittered_times(250, t_end, 4, start_ns=10_000_000),
    }
    policy = StagedConvNet(stages=default_stages(ft_window=3))
    runner = VirtualClockRunner(policy, coarse_like_streams(), latency_s=latency)
    actions = replay(runner, times, t_end)
    sched = schedule_episode(runner.stages, times, runner.now_ns)
    for st in runner.stages:
        recs = runner.records_of(st.name)
        picks = sched[st.name]
        assert [r.tick_ns for r in recs] == picks.tick_ns.tolist()
        for s in st.streams:
            assert [list(r.stream_idx[s]) for r in recs] == picks.stream_idx[s].tolist(), s
            assert [r.stream_staleness_ns[s] for r in recs] == \
                picks.stream_staleness_ns[s].tolist()
        for up in st.upstream:
            assert [r.upstream_tick[up] for r in recs] == picks.upstream_tick[up].tolist(), up
    # Before the first fast output is available there is no action, never a made-up one.
    first = next(i for i, a in enumerate(actions) if a is not None)
    assert all(a is None for a in actions[:first])
    assert all(a is not None and a.shape == (4,) and np.isfinite(a).all()
               for a in actions[first:])
    if latency is not None:
        assert first > 0


def test_action_depends_on_inputs_and_transitive_staleness_is_recorded() -> None:
    t_end = NS_PER_S // 2
    times = {s: jittered_times(r, t_end, i) for i, (s, r) in enumerate(
        [("third_person_rgb", 30), ("wrist_rgb", 30), ("force_torque", 250), ("proprio", 250)])}
    runner = VirtualClockRunner(StagedConvNet(), coarse_like_streams())
    actions = replay(runner, times, t_end)
    assert len({tuple(np.round(a, 6)) for a in actions if a is not None}) > 5
    last_fast = runner.records_of("fast")[-1]
    assert set(last_fast.input_staleness_ns) == set(times)
    slow = runner.records_of("slow")
    # the third-person frame behind the action is at least as old as the slow tick's own read
    assert last_fast.input_staleness_ns["third_person_rgb"] >= \
        slow[-1].stream_staleness_ns["third_person_rgb"]


def test_late_observation_is_refused() -> None:
    runner = VirtualClockRunner(StagedConvNet(), coarse_like_streams())
    runner.step_until(10_000_000)
    with pytest.raises(ValueError, match="before step_until"):
        runner.observe("force_torque", 5_000_000, np.zeros(6, np.float32))
