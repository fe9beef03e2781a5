"""The schedule rule shared by the dataset sampler, simulated evaluation and the runtime.

Stage *i* ticks at ``tau_k = k / rate_i`` (integer nanoseconds from episode start). At a tick
it reads, for each input stream, the latest sample captured at or before ``tau``; for each
upstream stage, the latest output *available* at ``tau`` (an output of a tick at ``t`` is
available from ``t + latency``). Before the first sample or output exists, the input is
missing: index ``-1`` and ``missing=True``, never a repeated or zero value.

One rule, two faces:

* :func:`schedule_episode` -- vectorised over recorded timestamp arrays (dataset sampler,
  offline analysis);
* :class:`IncrementalSchedule` -- fed sample by sample and tick by tick (evaluation on a virtual
  clock, the real-time runtime).

Both call :func:`latest_at_or_before`, so they cannot disagree.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from mrest.streams import NS_PER_S, StageSpec, validate_stages

MISSING = -1
"""Index used for an input that does not exist yet at a tick."""


def _rate_fraction(rate_hz: float) -> Fraction:
    return Fraction(rate_hz).limit_denominator(1_000_000)


def tick_time_ns(k: int | np.ndarray, rate_hz: float) -> int | np.ndarray:
    """Time of tick ``k`` of a stage at ``rate_hz``: ``floor(k * 1e9 / rate)`` exactly."""
    r = _rate_fraction(rate_hz)
    if isinstance(k, np.ndarray):
        # Python ints avoid int64 overflow of k * 1e9 * den for long episodes.
        return np.array([int(x) * NS_PER_S * r.denominator // r.numerator for x in k],
                        dtype=np.int64)
    return int(k) * NS_PER_S * r.denominator // r.numerator


def num_ticks(rate_hz: float, t_end_ns: int) -> int:
    """Number of ticks with ``tau <= t_end_ns`` (ticks start at 0)."""
    if t_end_ns < 0:
        return 0
    r = _rate_fraction(rate_hz)
    # largest k with k * 1e9 * den // num <= t_end  <=>  k * 1e9 * den < (t_end + 1) * num
    k_max = ((t_end_ns + 1) * r.numerator - 1) // (NS_PER_S * r.denominator)
    return int(k_max) + 1


def tick_times_ns(rate_hz: float, t_end_ns: int) -> np.ndarray:
    """All tick times ``tau_k <= t_end_ns`` of a stage, as int64 nanoseconds."""
    return np.asarray(tick_time_ns(np.arange(num_ticks(rate_hz, t_end_ns)), rate_hz),
                      dtype=np.int64).reshape(-1)


def latest_at_or_before(times_ns: np.ndarray | Sequence[int],
                        query_ns: np.ndarray | int) -> np.ndarray | int:
    """Index of the latest entry of sorted ``times_ns`` that is ``<= query_ns``; -1 if none.

    The single primitive of the rule. ``times_ns`` must be non-decreasing; ties resolve to the
    last equal entry (the most recent sample at that capture time).
    """
    if np.ndim(query_ns) == 0:
        if isinstance(times_ns, np.ndarray):
            return int(np.searchsorted(times_ns, int(query_ns), side="right")) - 1
        return bisect.bisect_right(times_ns, int(query_ns)) - 1
    t = np.asarray(times_ns, dtype=np.int64)
    return np.searchsorted(t, np.asarray(query_ns, dtype=np.int64), side="right") - 1


def window_indices(last_idx: np.ndarray | int, window: int) -> np.ndarray:
    """Expand latest indices into the last ``window`` indices, oldest first; -1 where missing.

    Shape: ``(...,)`` -> ``(..., window)``.
    """
    last = np.asarray(last_idx, dtype=np.int64)
    offsets = np.arange(-window + 1, 1, dtype=np.int64)  # (window,)
    idx = last[..., None] + offsets
    idx[(idx < 0) | (last[..., None] < 0)] = MISSING
    return idx


def check_sorted(times_ns: np.ndarray, what: str) -> None:
    """Raise if ``times_ns`` is not non-decreasing; the rule is undefined otherwise."""
    t = np.asarray(times_ns)
    if t.ndim != 1:
        raise ValueError(f"{what}: timestamps must be 1-D, got shape {t.shape}")
    if t.size > 1:
        bad = np.flatnonzero(np.diff(t) < 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{what}: timestamps not monotonic at sample {i + 1} "
                f"({int(t[i])} ns then {int(t[i + 1])} ns)"
            )


@dataclass
class StagePicks:
    """What one stage sees at each of its ticks over one episode."""

    stage: str
    tick_ns: np.ndarray
    """(K,) int64 tick times."""
    stream_idx: dict[str, np.ndarray] = field(default_factory=dict)
    """stream -> (K, window) int64 sample indices, oldest first, -1 = missing."""
    stream_staleness_ns: dict[str, np.ndarray] = field(default_factory=dict)
    """stream -> (K,) int64 ``tau - t_capture`` of the latest sample (-1 where missing)."""
    upstream_tick: dict[str, np.ndarray] = field(default_factory=dict)
    """upstream stage -> (K,) int64 index of the upstream tick whose output is used, -1 = none."""
    upstream_staleness_ns: dict[str, np.ndarray] = field(default_factory=dict)
    """upstream stage -> (K,) int64 ``tau - t_upstream_tick`` (-1 where missing)."""

    def __len__(self) -> int:
        return int(self.tick_ns.shape[0])

    def missing(self, name: str) -> np.ndarray:
        """(K,) bool: the latest sample of stream (or output of stage) ``name`` does not exist."""
        if name in self.stream_idx:
            return self.stream_idx[name][:, -1] < 0
        return self.upstream_tick[name] < 0


@dataclass
class EpisodeSchedule:
    """The rule applied to one whole episode: stage name -> :class:`StagePicks`."""

    stages: dict[str, StagePicks]

    def __getitem__(self, stage: str) -> StagePicks:
        return self.stages[stage]


def schedule_episode(stages: Sequence[StageSpec], stream_times_ns: Mapping[str, np.ndarray],
                     t_end_ns: int) -> EpisodeSchedule:
    """Vectorised face: apply the rule to every tick ``<= t_end_ns`` of every stage."""
    validate_stages(list(stages))
    for name, t in stream_times_ns.items():
        check_sorted(np.asarray(t), f"stream {name!r}")
    out: dict[str, StagePicks] = {}
    for st in stages:
        ticks = tick_times_ns(st.rate_hz, t_end_ns)
        picks = StagePicks(stage=st.name, tick_ns=ticks)
        for s in st.streams:
            if s not in stream_times_ns:
                raise KeyError(f"stage {st.name!r} needs stream {s!r}, which was not recorded")
            t = np.asarray(stream_times_ns[s], dtype=np.int64)
            last = np.asarray(latest_at_or_before(t, ticks), dtype=np.int64)
            picks.stream_idx[s] = window_indices(last, st.window(s))
            picks.stream_staleness_ns[s] = _staleness(ticks, t, last)
        for up in st.upstream:
            up_picks = out[up]
            up_spec = next(x for x in stages if x.name == up)
            avail = up_picks.tick_ns + up_spec.latency_ns
            last = np.asarray(latest_at_or_before(avail, ticks), dtype=np.int64)
            picks.upstream_tick[up] = last
            picks.upstream_staleness_ns[up] = _staleness(ticks, up_picks.tick_ns, last)
        out[st.name] = picks
    return EpisodeSchedule(stages=out)


def _staleness(ticks: np.ndarray, times: np.ndarray, last: np.ndarray) -> np.ndarray:
    stale = np.full(ticks.shape, MISSING, dtype=np.int64)
    ok = last >= 0
    stale[ok] = ticks[ok] - times[last[ok]]
    return stale


@dataclass(frozen=True)
class TickPicks:
    """What one stage sees at one tick (incremental face)."""

    stage: str
    k: int
    tick_ns: int
    stream_idx: dict[str, tuple[int, ...]]
    """stream -> window of sample indices (oldest first), -1 = missing."""
    stream_staleness_ns: dict[str, int]
    upstream_tick: dict[str, int]
    upstream_staleness_ns: dict[str, int]

    def missing(self, name: str) -> bool:
        if name in self.stream_idx:
            return self.stream_idx[name][-1] < 0
        return self.upstream_tick[name] < 0


class IncrementalSchedule:
    """Incremental face of the rule, fed samples and ticks as they happen.

    ``observe(stream, t_ns)`` records that a sample was captured at ``t_ns`` (per stream in
    non-decreasing order) and returns its index. ``tick(stage)`` computes what the stage's next
    tick reads, from what has been observed so far. Callers are responsible for observing every
    sample captured at or before a tick before ticking (a virtual clock does this exactly; the
    runtime does it as well as the wall clock allows, and measures staleness).
    """

    def __init__(self, stages: Sequence[StageSpec]):
        validate_stages(list(stages))
        self.stages = {s.name: s for s in stages}
        self._stream_t: dict[str, list[int]] = {}
        self._next_k: dict[str, int] = {s.name: 0 for s in stages}
        self._tick_t: dict[str, list[int]] = {s.name: [] for s in stages}
        self._avail_t: dict[str, list[int]] = {s.name: [] for s in stages}

    def observe(self, stream: str, t_ns: int) -> int:
        times = self._stream_t.setdefault(stream, [])
        t_ns = int(t_ns)
        if times and t_ns < times[-1]:
            raise ValueError(
                f"stream {stream!r}: timestamps not monotonic ({times[-1]} ns then {t_ns} ns)"
            )
        times.append(t_ns)
        return len(times) - 1

    def next_tick_ns(self, stage: str) -> int:
        """Time of the stage's next (not yet taken) tick."""
        return int(tick_time_ns(self._next_k[stage], self.stages[stage].rate_hz))

    def tick(self, stage: str) -> TickPicks:
        """Take the stage's next tick and return what it reads."""
        st = self.stages[stage]
        k = self._next_k[stage]
        tau = int(tick_time_ns(k, st.rate_hz))
        s_idx: dict[str, tuple[int, ...]] = {}
        s_stale: dict[str, int] = {}
        for s in st.streams:
            times = self._stream_t.get(s, [])
            last = int(latest_at_or_before(times, tau))
            s_idx[s] = tuple(int(i) for i in window_indices(last, st.window(s)))
            s_stale[s] = tau - times[last] if last >= 0 else MISSING
        u_tick: dict[str, int] = {}
        u_stale: dict[str, int] = {}
        for up in st.upstream:
            last = int(latest_at_or_before(self._avail_t[up], tau))
            u_tick[up] = last
            u_stale[up] = tau - self._tick_t[up][last] if last >= 0 else MISSING
        self._next_k[stage] = k + 1
        self._tick_t[stage].append(tau)
        self._avail_t[stage].append(tau + st.latency_ns)
        return TickPicks(stage, k, tau, s_idx, s_stale, u_tick, u_stale)

    def run_until(self, t_end_ns: int, stream_times_ns: Mapping[str, Sequence[int]]
                  ) -> list[TickPicks]:
        """Replay recorded streams and tick every stage in time order up to ``t_end_ns``.

        The virtual-clock driver: at each instant, samples captured at or before it are observed
        first, then stages tick in declaration order (upstream before downstream).
        """
        events: list[tuple[int, int, int, str]] = []  # (t, order, seq, name)
        for s, ts in stream_times_ns.items():
            events.extend((int(t), 0, i, s) for i, t in enumerate(ts) if int(t) <= t_end_ns)
        order = {name: i + 1 for i, name in enumerate(self.stages)}
        for name, st in self.stages.items():
            events.extend((int(t), order[name], i, name)
                          for i, t in enumerate(tick_times_ns(st.rate_hz, t_end_ns)))
        events.sort()
        out: list[TickPicks] = []
        for _t, kind, _i, name in events:
            if kind == 0:
                self.observe(name, _t)
            else:
                out.append(self.tick(name))
        return out
