"""Safety watchdog: trips on a stale required stream, N missed deadlines in a row, a stage
that raised, or a stage output / action that is not finite. The first trip wins and is kept
with its cause; the executor then holds the robot.

Clock-agnostic: callers pass the current time, so the rules are tested on a virtual clock.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from mrest.runtime.buffers import StreamBuffer


@dataclass(frozen=True)
class WatchdogConfig:
    """When the watchdog trips."""

    stale_consumer_periods: float = 3.0
    """A required stream trips when its newest sample is older than this many periods of the
    fastest stage that reads it (see :meth:`Watchdog.stale_limit_ns` for why)."""
    stale_periods: float = 3.0
    """... and never sooner than this many of the stream's own nominal periods (so a sensor
    slower than its reader, e.g. a 30 Hz camera read at 200 Hz, does not trip between frames).
    With no reader known (a bare :class:`Watchdog`), this alone is the limit."""
    stale_limits_ms: Mapping[str, float] = field(default_factory=dict)
    """Per stream: an explicit limit in ms that replaces the derived one."""
    max_consecutive_misses: int = 5
    """A stage trips after this many deadline misses in a row."""
    check_hz: float = 500.0
    """How often the executor's watchdog thread checks the streams."""
    startup_grace_s: float = 0.5
    """Stream staleness is not checked for this long after the start (a robot's first camera
    frame and the first forward passes can take a moment)."""


@dataclass(frozen=True)
class Trip:
    """Why the watchdog tripped."""

    cause: str
    """``"stale_stream"``, ``"deadline_misses"``, ``"stage_error"``, ``"nonfinite_output"``
    (a stage output or action held NaN / inf and was rejected) or ``"robot_error"``."""
    source: str
    """The stream or stage at fault."""
    detail: str
    """Human-readable explanation."""
    t_ns: int
    """Clock time of detection."""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


class Watchdog:
    """Applies the three rules; thread-safe, and the first trip is final."""

    def __init__(self, config: WatchdogConfig, buffers: Mapping[str, StreamBuffer],
                 required: tuple[str, ...] | None = None, start_ns: int = 0,
                 readers: Mapping[str, tuple[str, float]] | None = None):
        """``readers``: stream -> (name, rate in Hz) of the fastest stage that reads it."""
        self.config = config
        self.buffers = dict(buffers)
        self.required = tuple(required if required is not None else sorted(self.buffers))
        self.start_ns = start_ns
        self.readers = dict(readers or {})
        unknown = sorted(set(config.stale_limits_ms) - set(self.buffers))
        if unknown:
            raise ValueError(f"stale limits given for streams no stage reads: {unknown} "
                             f"(streams: {sorted(self.buffers)})")
        bad = {s: v for s, v in config.stale_limits_ms.items()
               if not (math.isfinite(v) and v > 0)}
        if bad:
            raise ValueError(f"stale limits must be finite and > 0 ms, got {bad}")
        self._misses: dict[str, int] = {}
        self._lock = threading.Lock()
        self.trip: Trip | None = None

    def stale_limit_ns(self, stream: str) -> int:
        """How old the newest sample of ``stream`` may be before the watchdog trips.

        Default: ``stale_consumer_periods`` periods of the fastest stage that reads the stream,
        but at least ``stale_periods`` of the stream's own periods. Why the reader's period:
        the policy sees a stream only at its reader's ticks, so in normal running the sample
        behind an action is already up to one reader period old (a 75 Hz fast stage reads
        force-torque every 13.3 ms), and a delivery gap shorter than that changes at most
        which sample one tick reads. What the watchdog must catch is the policy acting on the
        same old sample tick after tick -- control open loop in that sensor: three reader
        periods is three ticks in a row. A limit in the stream's own periods does not mean
        that: three periods of a 250 Hz stream (12 ms) is less than one 75 Hz tick, and an
        ordinary (non-real-time) kernel stalls a process for 10-20 ms now and then, so it
        stopped runs that had lost no control tick. Defaults: force-torque and proprio read by
        the 75 Hz fast stage 40 ms, the 30 Hz wrist camera read by the 20 Hz mid stage 150 ms,
        the third-person camera read at 5 Hz 600 ms. ``stale_limits_ms`` sets a stream's
        limit outright."""
        if stream in self.config.stale_limits_ms:
            return round(self.config.stale_limits_ms[stream] * 1e6)
        own = self.config.stale_periods * self.buffers[stream].spec.period_ns
        reader = self.readers.get(stream)
        by_reader = self.config.stale_consumer_periods * 1e9 / reader[1] if reader else 0.0
        return round(max(own, by_reader))

    def _limit_reason(self, stream: str) -> str:
        if stream in self.config.stale_limits_ms:
            return "configured"
        own = self.config.stale_periods * self.buffers[stream].spec.period_ns
        reader = self.readers.get(stream)
        if reader and self.config.stale_consumer_periods * 1e9 / reader[1] >= own:
            return (f"{self.config.stale_consumer_periods:g} periods of the {reader[1]:g} Hz "
                    f"{reader[0]!r} stage that reads it")
        return f"{self.config.stale_periods:g} periods"

    def _set(self, trip: Trip) -> Trip:
        with self._lock:
            if self.trip is None:
                self.trip = trip
            return self.trip

    def check_streams(self, now_ns: int) -> Trip | None:
        """Trip if a required stream's newest sample is older than its limit at ``now_ns``."""
        grace_end = self.start_ns + round(self.config.startup_grace_s * 1e9)
        if now_ns <= grace_end:
            return None
        for s in self.required:
            last = self.buffers[s].latest_time_ns()
            limit = self.stale_limit_ns(s)
            if last is None:
                if now_ns > grace_end + limit:
                    return self._set(Trip("stale_stream", s, f"stream {s!r} never published "
                                          f"(waited {(now_ns - self.start_ns) / 1e6:.1f} ms)",
                                          now_ns))
                continue
            if now_ns - last > limit:
                return self._set(Trip(
                    "stale_stream", s,
                    f"stream {s!r}: newest sample is {(now_ns - last) / 1e6:.2f} ms old, limit "
                    f"{limit / 1e6:.2f} ms ({self._limit_reason(s)})", now_ns))
        return None

    def note_tick(self, stage: str, missed_deadline: bool, now_ns: int) -> Trip | None:
        """Count a stage's deadline misses in a row; trip at the configured number."""
        n = self._misses.get(stage, 0) + 1 if missed_deadline else 0
        self._misses[stage] = n
        if n >= self.config.max_consecutive_misses:
            return self._set(Trip("deadline_misses", stage,
                                  f"stage {stage!r} missed {n} deadlines in a row", now_ns))
        return None

    def note_nonfinite(self, stage: str, detail: str, now_ns: int) -> Trip:
        """A stage output or action was NaN / inf (rejected, never sent): trip at once."""
        return self._set(Trip("nonfinite_output", stage, detail, now_ns))

    def note_error(self, stage: str, error: BaseException, now_ns: int) -> Trip:
        return self._set(Trip("stage_error", stage,
                              f"stage {stage!r} raised {type(error).__name__}: {error}", now_ns))
