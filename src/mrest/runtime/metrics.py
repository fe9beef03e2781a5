"""Runtime metrics: per stage achieved rate, latency and lateness percentiles, deadline misses;
per action the staleness of every input. Collected from :class:`~mrest.runtime.stepper.TickRecord`s.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrest.runtime.stepper import TickRecord


def percentiles_ms(values_ns: Sequence[int] | np.ndarray) -> dict[str, float]:
    """{p50, p99, max} in milliseconds (NaN when empty)."""
    v = np.asarray(values_ns, dtype=np.float64) / 1e6
    if v.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


@dataclass
class StageCounters:
    """Per-stage counts the executor keeps besides the records."""

    deadline_misses: int = 0
    """Ticks that finished after the next tick was due."""
    skipped_ticks: int = 0
    """Ticks never run because the stage was still busy when they were due."""
    nonfinite_outputs: int = 0
    """Outputs (or, for the action stage, actions) rejected for holding NaN / inf."""


@dataclass
class RunMetrics:
    """Thread-safe sink of tick records plus counters; :meth:`summary` makes the JSON."""

    stage_rates_hz: dict[str, float]
    action_stage: str
    max_records: int = 2_000_000
    records: list[TickRecord] = field(default_factory=list)
    counters: dict[str, StageCounters] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        for s in self.stage_rates_hz:
            self.counters.setdefault(s, StageCounters())

    def add(self, rec: TickRecord, missed_deadline: bool, skipped: int) -> None:
        with self._lock:
            if len(self.records) < self.max_records:
                self.records.append(rec)
            c = self.counters[rec.stage]
            c.deadline_misses += int(missed_deadline)
            c.skipped_ticks += skipped

    def add_nonfinite(self, stage: str) -> None:
        with self._lock:
            self.counters[stage].nonfinite_outputs += 1

    def of(self, stage: str) -> list[TickRecord]:
        with self._lock:
            return [r for r in self.records if r.stage == stage]

    def achieved_hz(self, stage: str, duration_s: float) -> float:
        recs = self.of(stage)
        return len(recs) / duration_s if duration_s > 0 else float("nan")

    def stage_summary(self, stage: str, duration_s: float) -> dict[str, Any]:
        recs = self.of(stage)
        c = self.counters[stage]
        return {
            "target_hz": self.stage_rates_hz[stage],
            "achieved_hz": self.achieved_hz(stage, duration_s),
            "ticks": len(recs),
            "latency_ms": percentiles_ms([r.latency_ns for r in recs]),
            "lateness_ms": percentiles_ms([r.lateness_ns for r in recs]),
            "deadline_misses": c.deadline_misses,
            "skipped_ticks": c.skipped_ticks,
            "nonfinite_outputs": c.nonfinite_outputs,
        }

    def action_staleness(self) -> dict[str, np.ndarray]:
        """stream -> (A,) staleness in ns of that input behind each action (-1 = missing)."""
        recs = self.of(self.action_stage)
        names = sorted({s for r in recs for s in r.input_staleness_ns})
        return {s: np.array([r.input_staleness_ns.get(s, -1) for r in recs], np.int64)
                for s in names}

    def summary(self, duration_s: float, per_action: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "duration_s": duration_s,
            "stages": {s: self.stage_summary(s, duration_s) for s in self.stage_rates_hz},
        }
        stale = self.action_staleness()
        out["action_staleness_ms"] = {
            s: {**percentiles_ms(v[v >= 0]), "missing": int((v < 0).sum())}
            for s, v in stale.items()
        }
        if per_action:
            out["ticks"] = {}
            for s in self.stage_rates_hz:
                rs = self.of(s)
                out["ticks"][s] = {"tick_ns": [r.tick_ns for r in rs],
                                   "start_ns": [r.start_ns for r in rs],
                                   "end_ns": [r.end_ns for r in rs]}
            recs = self.of(self.action_stage)
            out["actions"] = {
                "tick_ns": [r.tick_ns for r in recs],
                "staleness_ns": {s: v.tolist() for s, v in stale.items()},
            }
        return out
