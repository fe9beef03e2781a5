"""Stream and stage specs: the one contract between suites, data, methods and the runtime.

A *stream* is one sensor at its native rate; a *stage* is one network that ticks at its own
rate over some streams and the cached outputs of upstream stages. Suites declare streams,
policies declare stages, and everything else (store, sampler, evaluation, runtime) only reads
these specs, so N suites and M methods cost N + M code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from mrest.errors import ConfigError

NS_PER_S = 1_000_000_000


class StreamKind(StrEnum):
    """What a stream carries; decides how it is stored, augmented and embedded."""

    RGB = "rgb"
    FORCE_TORQUE = "force_torque"
    PROPRIO = "proprio"
    ACTION = "action"
    STATE = "state"


@dataclass(frozen=True)
class StreamSpec:
    """One sensor (or the action) at its native rate."""

    name: str
    """Unique stream name, e.g. ``"third_person_rgb"``."""
    kind: StreamKind
    """What the samples are (camera image, wrench, proprioception, ...)."""
    shape: tuple[int, ...]
    """Shape of one sample, e.g. ``(H, W, 3)`` for RGB or ``(6,)`` for force-torque."""
    dtype: str
    """NumPy dtype name of one sample, e.g. ``"uint8"`` or ``"float32"``."""
    rate_hz: float
    """Nominal capture rate; real timestamps may jitter or drop frames around it."""

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"stream name {self.name!r} must be non-empty and contain no '/'")
        if self.rate_hz <= 0:
            raise ValueError(f"stream {self.name!r}: rate_hz must be > 0, got {self.rate_hz}")
        object.__setattr__(self, "kind", StreamKind(self.kind))
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        object.__setattr__(self, "dtype", np.dtype(self.dtype).name)

    @property
    def period_ns(self) -> int:
        """Nominal sample period in integer nanoseconds (rounded)."""
        return round(NS_PER_S / self.rate_hz)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": str(self.kind),
            "shape": list(self.shape),
            "dtype": self.dtype,
            "rate_hz": self.rate_hz,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StreamSpec:
        try:
            return cls(
                name=d["name"],
                kind=StreamKind(d["kind"]),
                shape=tuple(d["shape"]),
                dtype=d["dtype"],
                rate_hz=float(d["rate_hz"]),
            )
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"invalid stream spec {d!r}: {e}") from e


@dataclass(frozen=True)
class StageSpec:
    """One network of a policy, ticking at ``tau = k / rate_hz`` (see ``mrest.schedule``)."""

    name: str
    """Stage name, e.g. ``"slow"``, ``"mid"``, ``"fast"``."""
    rate_hz: float
    """Tick rate of the stage."""
    streams: tuple[str, ...] = ()
    """Input streams read at each tick (latest sample captured at or before the tick)."""
    upstream: tuple[str, ...] = ()
    """Upstream stages whose latest *available* output is read at each tick."""
    latency_s: float = 0.0
    """Output becomes available ``latency_s`` after the tick (0 = ideal setting)."""
    history: dict[str, int] = field(default_factory=dict)
    """Optional per-stream window length (last k samples at or before the tick); default 1."""

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"stage {self.name!r}: rate_hz must be > 0, got {self.rate_hz}")
        if self.latency_s < 0:
            raise ValueError(f"stage {self.name!r}: latency_s must be >= 0")
        object.__setattr__(self, "streams", tuple(self.streams))
        object.__setattr__(self, "upstream", tuple(self.upstream))
        object.__setattr__(self, "history", dict(self.history))
        for s, k in self.history.items():
            if s not in self.streams or k < 1:
                raise ValueError(f"stage {self.name!r}: bad history entry {s!r}: {k}")

    @property
    def latency_ns(self) -> int:
        return round(self.latency_s * NS_PER_S)

    def window(self, stream: str) -> int:
        """Number of samples of ``stream`` this stage reads per tick."""
        return self.history.get(stream, 1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rate_hz": self.rate_hz,
            "streams": list(self.streams),
            "upstream": list(self.upstream),
            "latency_s": self.latency_s,
            "history": dict(self.history),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StageSpec:
        try:
            return cls(
                name=d["name"],
                rate_hz=float(d["rate_hz"]),
                streams=tuple(d.get("streams", ())),
                upstream=tuple(d.get("upstream", ())),
                latency_s=float(d.get("latency_s", 0.0)),
                history={k: int(v) for k, v in d.get("history", {}).items()},
            )
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"invalid stage spec {d!r}: {e}") from e


def validate_stages(stages: list[StageSpec] | tuple[StageSpec, ...],
                    streams: dict[str, StreamSpec] | None = None) -> None:
    """Check that stage names are unique, upstreams come earlier, and streams exist."""
    seen: set[str] = set()
    for st in stages:
        if st.name in seen:
            raise ValueError(f"duplicate stage name {st.name!r}")
        for up in st.upstream:
            if up not in seen:
                raise ValueError(
                    f"stage {st.name!r}: upstream {up!r} must be declared before it"
                )
        if streams is not None:
            for s in st.streams:
                if s not in streams:
                    raise ValueError(
                        f"stage {st.name!r} reads stream {s!r}, which is not among "
                        f"{sorted(streams)}"
                    )
        seen.add(st.name)


def with_latencies(stages: tuple[StageSpec, ...], latency_s: dict[str, float]
                   ) -> tuple[StageSpec, ...]:
    """Return copies of ``stages`` with the given per-stage latencies (latency-aware setting)."""
    from dataclasses import replace

    unknown = set(latency_s) - {s.name for s in stages}
    if unknown:
        raise ValueError(f"latency given for unknown stages {sorted(unknown)}")
    return tuple(replace(s, latency_s=latency_s.get(s.name, s.latency_s)) for s in stages)


def parse_stage_values(items: Sequence[str], flag: str, expected: str,
                       ok: Callable[[float], bool]) -> dict[str, float]:
    """Parse repeated ``STAGE=NUMBER`` settings (``--rate fast=200``, ``--latency-ms slow=120``).

    An item without ``=``, with an empty stage, or whose number is not ``ok`` raises
    :class:`~mrest.errors.ConfigError` naming the flag, the item and ``expected``.
    """
    out: dict[str, float] = {}
    for item in items:
        stage, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not stage or not ok(value):
            raise ConfigError(f"{flag} {item!r}: expected {expected}")
        out[stage] = value
    return out


@dataclass(frozen=True)
class TargetLead:
    """Where a suite's proprioception carries the controller's commanded target, as its lead
    over the measured hand (``target - hand``), and which action dims move that target.

    A suite whose actions move a commanded target (MT-Coarse: ``dx, dy, dz`` per tick) records
    this in its metadata (``suite["target_lead"]``), so that a policy can learn where the target
    should be relative to the hand (a position command) and convert it back to the suite's
    delta action with the lead it observes: ``delta = (target - hand) - lead``.
    """

    stream: str
    """The proprioception stream that carries the lead."""
    index: tuple[int, ...]
    """Its dims holding the lead, one per moved action dim."""
    action_index: tuple[int, ...]
    """Action dims that move the commanded target (same order as ``index``)."""
    max_lead_m: float
    """How far the suite lets the target lead the hand, per axis (labels are clipped to it)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", tuple(int(i) for i in self.index))
        object.__setattr__(self, "action_index", tuple(int(i) for i in self.action_index))
        if not self.index or len(self.index) != len(self.action_index):
            raise ValueError(f"target lead: {len(self.index)} lead dims for "
                             f"{len(self.action_index)} action dims")
        if not self.max_lead_m > 0:
            raise ValueError(f"target lead: max_lead_m must be > 0, got {self.max_lead_m}")

    def to_dict(self) -> dict[str, Any]:
        return {"stream": self.stream, "index": list(self.index),
                "action_index": list(self.action_index), "max_lead_m": self.max_lead_m}

    @classmethod
    def from_suite(cls, suite: dict[str, Any] | None) -> TargetLead | None:
        """The suite metadata's ``target_lead`` entry, or None where the suite has none."""
        d = (suite or {}).get("target_lead")
        if not d:
            return None
        return cls(str(d["stream"]), tuple(d["index"]), tuple(d["action_index"]),
                   float(d["max_lead_m"]))
