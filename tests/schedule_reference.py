"""A reference incremental reading of the schedule rule, for tests only.

Fed samples and ticks as they happen and keeping every timestamp (unbounded memory: the runtime
uses its ring-buffer stepper instead), it is an independent second reading of DESIGN.md's rule
that tests hold the vectorised face, the sampler and the staged policy against.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from mrest.schedule import MISSING, latest_at_or_before, tick_time_ns, tick_times_ns, window_indices
from mrest.streams import StageSpec, validate_stages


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
