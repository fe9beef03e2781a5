"""Property tests of the schedule rule: the vectorised face and the tests' incremental reference,
against a brute-force reading of DESIGN.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrest.schedule import (
    MISSING,
    latest_at_or_before,
    num_ticks,
    schedule_episode,
    tick_time_ns,
    tick_times_ns,
    window_indices,
)
from mrest.streams import NS_PER_S, StageSpec
from schedule_reference import IncrementalSchedule
from schedule_scenarios import scenario

# ---------------------------------------------------------------- brute-force reference


def brute_latest(times: np.ndarray, tau: int) -> int:
    best = MISSING
    for i, t in enumerate(times):
        if t <= tau:
            best = i
    return best


# ---------------------------------------------------------------- tests


def test_tick_times_exact_for_rates_that_do_not_divide():
    # 75 Hz does not divide 1e9 ns; ticks are floor(k * 1e9 / 75), with no drift over an hour.
    assert tick_time_ns(1, 75.0) == 13_333_333
    assert tick_time_ns(75, 75.0) == NS_PER_S
    assert tick_time_ns(75 * 3600, 75.0) == 3600 * NS_PER_S
    assert tick_time_ns(20, 20.0) == NS_PER_S
    t = tick_times_ns(75.0, NS_PER_S)
    assert t[0] == 0 and t[-1] == NS_PER_S and len(t) == 76


@given(st.sampled_from([5.0, 20.0, 75.0, 29.97, 250.0, 333.0]), st.integers(-5, 3 * NS_PER_S))
def test_num_ticks_matches_definition(rate, t_end):
    n = num_ticks(rate, t_end)
    if n:
        assert tick_time_ns(n - 1, rate) <= t_end
    assert tick_time_ns(n, rate) > t_end


def test_missing_before_first_sample_is_explicit():
    stages = (StageSpec("s", 10.0, ("cam",)),)
    picks = schedule_episode(stages, {"cam": np.array([150_000_000, 250_000_000])}, 300_000_000)
    idx = picks["s"].stream_idx["cam"][:, 0]
    assert idx.tolist() == [MISSING, MISSING, 0, 1]
    assert picks["s"].missing("cam").tolist() == [True, True, False, False]
    assert picks["s"].stream_staleness_ns["cam"].tolist() == [-1, -1, 50_000_000, 50_000_000]


def test_upstream_output_available_only_after_latency():
    stages = (
        StageSpec("slow", 5.0, (), latency_s=0.1),
        StageSpec("fast", 20.0, (), ("slow",)),
    )
    picks = schedule_episode(stages, {}, 400_000_000)
    # slow ticks at 0, 200 ms; available at 100, 300 ms. fast ticks every 50 ms.
    assert picks["fast"].upstream_tick["slow"].tolist() == [-1, -1, 0, 0, 0, 0, 1, 1, 1]
    assert picks["fast"].upstream_staleness_ns["slow"][2] == 100_000_000


def test_ties_pick_sample_captured_exactly_at_tick():
    assert latest_at_or_before(np.array([0, 10, 10, 20]), 10) == 2
    assert latest_at_or_before([0, 10, 10, 20], 10) == 2
    assert latest_at_or_before(np.array([5]), 4) == MISSING


def test_window_marks_partial_history_missing():
    w = window_indices(np.array([-1, 0, 2]), 3)
    assert w.tolist() == [[-1, -1, -1], [-1, -1, 0], [0, 1, 2]]


def test_non_monotonic_timestamps_rejected_by_both_faces():
    stages = (StageSpec("s", 10.0, ("cam",)),)
    with pytest.raises(ValueError, match="cam.*not monotonic"):
        schedule_episode(stages, {"cam": np.array([0, 20, 10])}, 100)
    inc = IncrementalSchedule(stages)
    inc.observe("cam", 20)
    with pytest.raises(ValueError, match="cam.*not monotonic"):
        inc.observe("cam", 10)


def test_upstream_must_be_declared_first():
    with pytest.raises(ValueError, match="upstream"):
        schedule_episode((StageSpec("fast", 10.0, (), ("slow",)),), {}, 100)


@settings(max_examples=60, deadline=None)
@given(scenario())
def test_vectorised_face_matches_brute_force(sc):
    stages, times, t_end = sc
    picks = schedule_episode(stages, times, t_end)
    for spec in stages:
        p = picks[spec.name]
        for k, tau in enumerate(p.tick_ns):
            assert tau == tick_time_ns(k, spec.rate_hz) <= t_end
            for s in spec.streams:
                last = brute_latest(times[s], int(tau))
                assert p.stream_idx[s][k, -1] == last
                assert p.missing(s)[k] == (last == MISSING)
                if last != MISSING:
                    assert times[s][last] <= tau
                    assert p.stream_staleness_ns[s][k] == tau - times[s][last]
            for up in spec.upstream:
                up_spec = next(x for x in stages if x.name == up)
                avail = picks[up].tick_ns + up_spec.latency_ns
                assert p.upstream_tick[up][k] == brute_latest(avail, int(tau))


@settings(max_examples=60, deadline=None)
@given(scenario())
def test_incremental_face_agrees_with_vectorised_face(sc):
    stages, times, t_end = sc
    picks = schedule_episode(stages, times, t_end)
    ticks = IncrementalSchedule(stages).run_until(t_end, times)
    seen = {s.name: 0 for s in stages}
    for tp in ticks:
        p = picks[tp.stage]
        k = seen[tp.stage]
        assert tp.k == k and tp.tick_ns == p.tick_ns[k]
        for s, idx in tp.stream_idx.items():
            assert list(idx) == p.stream_idx[s][k].tolist()
            assert tp.stream_staleness_ns[s] == p.stream_staleness_ns[s][k]
        for up, uk in tp.upstream_tick.items():
            assert uk == p.upstream_tick[up][k]
            assert tp.upstream_staleness_ns[up] == p.upstream_staleness_ns[up][k]
        seen[tp.stage] += 1
    assert seen == {name: len(p) for name, p in picks.stages.items()}


@settings(max_examples=40, deadline=None)
@given(scenario())
def test_staleness_is_bounded_by_gaps_and_latency(sc):
    """A stage never sees the future, and never an upstream output older than needed."""
    stages, times, t_end = sc
    picks = schedule_episode(stages, times, t_end)
    for spec in stages:
        p = picks[spec.name]
        for up in spec.upstream:
            up_spec = next(x for x in stages if x.name == up)
            ok = ~p.missing(up)
            stale = p.upstream_staleness_ns[up][ok]
            assert (stale >= up_spec.latency_ns).all()
            # at most one upstream period plus latency (plus 1 ns of tick rounding)
            assert (stale <= NS_PER_S / up_spec.rate_hz + up_spec.latency_ns + 1).all()
