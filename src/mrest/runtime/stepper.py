"""The synchronous, clock-agnostic core of the runtime: read inputs by the rule, run, publish.

:class:`PolicyStepper` owns one :class:`~mrest.runtime.buffers.StreamBuffer` per stream and one
:class:`~mrest.runtime.buffers.StageOutputBuffer` per stage. :meth:`PolicyStepper.run_tick`
applies the schedule rule of :mod:`mrest.schedule` to one tick of one stage -- for each input
stream the latest sample captured at or before ``tau`` (a window for stages with history), for
each upstream stage the latest output *available* at ``tau`` -- builds a batch-1
:class:`~mrest.policy_api.StageInputs` with missing masks, calls ``policy.stage_forward`` and
publishes the output with its tick time, availability time and the capture time of every sample
it depends on. It returns a :class:`TickRecord`.

Two drivers use it: the threaded wall-clock executor (:mod:`mrest.runtime.executor`) and the
deterministic single-thread virtual-clock driver below, :class:`VirtualClockRunner`, which is the
API simulated evaluation uses::

    runner = VirtualClockRunner(policy, env.stream_specs, latency_s=None, instruction=text)
    for each control tick at time t_ns:
        for every new sample (stream, capture t, value) with capture t <= t_ns:
            runner.observe(stream, t, value)        # per stream in time order
        action = runner.step_until(t_ns)            # np.ndarray (action_dim,) or None
    runner.records                                  # list[TickRecord], in execution order

``step_until(t)`` runs every tick with ``tau <= t`` of every stage in time order (at equal times
upstream stages first, as the dataset's schedule orders them) and
returns the newest action *available* at ``t`` (None before the first one). ``latency_s=None``
keeps the latencies of the policy's stage specs (0 = ideal setting); a float or per-stage dict
sets the latency-aware setting. Observe every sample captured at or before ``t`` before calling
``step_until(t)``: a sample observed later than a tick that could have used it is a bug in the
caller, and is refused with an error rather than silently skewing the schedule.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mrest.chunks import ChunkBlend
from mrest.policy_api import StagedPolicy, StageInputs
from mrest.runtime.buffers import StageOutput, StageOutputBuffer, StreamBuffer
from mrest.schedule import MISSING, tick_time_ns
from mrest.streams import StageSpec, StreamSpec, validate_stages, with_latencies


@dataclass(frozen=True)
class TickRecord:
    """What one stage read and did at one tick (field names follow ``schedule.TickPicks``)."""

    stage: str
    k: int
    tick_ns: int
    """Tick time ``tau_k``."""
    start_ns: int
    """Clock time the computation started (== ``tick_ns`` on the virtual clock)."""
    end_ns: int
    """Clock time it finished (== ``tick_ns`` on the virtual clock)."""
    avail_ns: int
    """When its output became available downstream."""
    stream_idx: dict[str, tuple[int, ...]]
    """stream -> global sample indices of the window read, oldest first, -1 = missing."""
    stream_staleness_ns: dict[str, int]
    """stream -> ``tau - capture`` of the newest sample read, -1 = missing."""
    upstream_tick: dict[str, int]
    """upstream stage -> tick index of the output read, -1 = none available."""
    upstream_staleness_ns: dict[str, int]
    """upstream stage -> ``tau - tick time`` of the output read, -1 = none."""
    input_staleness_ns: dict[str, int]
    """Every stream this output depends on, directly or through upstream stages ->
    ``tau - capture`` of the newest sample of it behind this output (-1 = missing)."""

    @property
    def latency_ns(self) -> int:
        return self.end_ns - self.start_ns

    @property
    def lateness_ns(self) -> int:
        """How late the computation started after its tick time."""
        return self.start_ns - self.tick_ns


@dataclass
class _Read:
    inputs: StageInputs
    stream_idx: dict[str, tuple[int, ...]] = field(default_factory=dict)
    stream_stale: dict[str, int] = field(default_factory=dict)
    upstream_tick: dict[str, int] = field(default_factory=dict)
    upstream_stale: dict[str, int] = field(default_factory=dict)
    capture_ns: dict[str, int] = field(default_factory=dict)


def resolve_latencies(stages: tuple[StageSpec, ...],
                      latency_s: float | Mapping[str, float] | None) -> tuple[StageSpec, ...]:
    """None keeps the specs' latencies; a float applies to every stage; a dict per stage."""
    if latency_s is None:
        return stages
    if isinstance(latency_s, Mapping):
        return with_latencies(stages, dict(latency_s))
    return with_latencies(stages, {s.name: float(latency_s) for s in stages})


class NonFiniteOutput(ValueError):
    """A stage returned NaN or an infinite value (with ``PolicyStepper(check_finite=True)``);
    the output was not published."""

    def __init__(self, stage: str, k: int):
        super().__init__(f"stage {stage!r} produced a non-finite output at tick {k}; it was "
                         "rejected")
        self.stage = stage
        self.k = k


def all_finite(value: Any) -> bool:
    """True if every floating tensor / array in a (nested) tuple, list or dict is finite."""
    if isinstance(value, torch.Tensor):
        return not value.is_floating_point() or bool(torch.isfinite(value).all())
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "fc" or bool(np.isfinite(value).all())
    if isinstance(value, list | tuple):
        return all(all_finite(v) for v in value)
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, float):
        return bool(np.isfinite(value))
    return True


def action_to_numpy(value: Any) -> np.ndarray:
    """Last-stage output (1, action_dim) tensor -> (action_dim,) float32 array."""
    arr = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    return np.asarray(arr, dtype=np.float32).reshape(-1)


class PolicyStepper:
    """Buffers plus the one-tick step of every stage; no threads, no clock of its own."""

    def __init__(self, policy: StagedPolicy, stream_specs: Mapping[str, StreamSpec],
                 stages: tuple[StageSpec, ...] | None = None, instruction: str = "",
                 buffer_seconds: float = 2.0, output_capacity: int = 32,
                 check_finite: bool = False):
        self.policy = policy
        self.check_finite = check_finite
        """Refuse a stage output holding NaN / inf: not published, counted in
        :attr:`nonfinite_outputs`, :class:`NonFiniteOutput` raised (the real-time executor
        turns it into a watchdog trip: the robot holds)."""
        self.stages: tuple[StageSpec, ...] = tuple(stages if stages is not None
                                                   else policy.stages)
        specs = dict(stream_specs)
        validate_stages(self.stages, specs)
        self.instruction = instruction
        self.spec = {s.name: s for s in self.stages}
        needed = sorted({s for st in self.stages for s in st.streams})
        self.streams: dict[str, StreamBuffer] = {}
        for name in needed:
            longest = max(st.window(name) for st in self.stages if name in st.streams)
            self.streams[name] = StreamBuffer.for_seconds(specs[name], buffer_seconds,
                                                          min_capacity=longest + 8)
        self.outputs = {st.name: StageOutputBuffer(st.name, output_capacity)
                        for st in self.stages}
        self.action_stage = self.stages[-1].name
        self.nonfinite_outputs = {st.name: 0 for st in self.stages}
        self.chunk_blend: ChunkBlend | None = getattr(policy, "chunk_blend", None)
        """How the last stage's action chunks become one action (None: it returns actions)."""
        if self.chunk_blend is not None:
            output_capacity = max(output_capacity, self.chunk_blend.horizon + 2)
            self.outputs[self.action_stage] = StageOutputBuffer(self.action_stage,
                                                                output_capacity)

    # ---------------------------------------------------------------- sensors

    def observe(self, stream: str, t_ns: int, sample: Any) -> int | None:
        """Write one sample of a stream the policy reads; streams it ignores are dropped.

        Returns the global sample index, or None if the sample was rejected (non-finite,
        time going backwards) or the stream is not read by any stage.
        """
        buf = self.streams.get(stream)
        return None if buf is None else buf.write(int(t_ns), sample)

    # ---------------------------------------------------------------- one tick

    def read_inputs(self, spec: StageSpec, tau: int) -> _Read:
        """Apply the schedule rule at ``tau`` and build a batch-1 StageInputs."""
        r = _Read(StageInputs(instruction=[self.instruction]))
        for s in spec.streams:
            w = self.streams[s].read_window(tau, spec.window(s))
            r.inputs.streams[s] = torch.from_numpy(w.data).unsqueeze(0)  # (1, window, *shape)
            r.inputs.stream_missing[s] = torch.tensor([[i < 0 for i in w.idx]])  # (1, window)
            r.stream_idx[s] = w.idx
            newest = w.capture_ns[-1]
            r.stream_stale[s] = tau - newest if newest >= 0 else MISSING
            r.capture_ns[s] = newest
        for up in spec.upstream:
            out = self.outputs[up].latest_available_at(tau)
            r.inputs.upstream[up] = None if out is None else out.value
            r.inputs.upstream_missing[up] = torch.tensor([out is None])  # (1,)
            r.upstream_tick[up] = MISSING if out is None else out.k
            r.upstream_stale[up] = MISSING if out is None else tau - out.tick_ns
            for s, t in (out.capture_ns.items() if out is not None else ()):
                r.capture_ns[s] = max(r.capture_ns.get(s, MISSING), t)
            if out is None:
                for s in self._streams_behind(up):
                    r.capture_ns.setdefault(s, MISSING)
        return r

    def _streams_behind(self, stage: str) -> set[str]:
        spec = self.spec[stage]
        out = set(spec.streams)
        for up in spec.upstream:
            out |= self._streams_behind(up)
        return out

    def run_tick(self, stage: str, k: int, now_ns: Callable[[], int] | None = None
                 ) -> TickRecord:
        """Run tick ``k`` of ``stage`` and publish its output.

        ``now_ns`` is the clock to time the computation with; without one (virtual clock) the
        computation takes no time. The output becomes available at ``tau + latency`` or, on a
        real clock, when it finished if that is later. Exceptions from the policy propagate;
        with ``check_finite`` a non-finite output raises :class:`NonFiniteOutput` unpublished.
        """
        spec = self.spec[stage]
        tau = int(tick_time_ns(k, spec.rate_hz))
        start = now_ns() if now_ns is not None else tau
        r = self.read_inputs(spec, tau)
        with torch.inference_mode():
            value = self.policy.stage_forward(stage, r.inputs)
        end = now_ns() if now_ns is not None else tau
        if self.check_finite and not all_finite(value):
            self.nonfinite_outputs[stage] += 1
            raise NonFiniteOutput(stage, k)
        avail = max(end, tau + spec.latency_ns)
        self.outputs[stage].publish(StageOutput(k, tau, avail, value, dict(r.capture_ns)))
        staleness = {s: (tau - t if t >= 0 else MISSING) for s, t in r.capture_ns.items()}
        return TickRecord(stage, k, tau, start, end, avail, r.stream_idx, r.stream_stale,
                          r.upstream_tick, r.upstream_stale, staleness)

    def action_at(self, t_ns: int, for_ns: int | None = None) -> np.ndarray | None:
        """The action for control time ``for_ns`` (default ``t_ns``) from the last stage's
        outputs available at ``t_ns``, as (action_dim,) float32, or None before the first.

        A policy that returns actions: the newest one. A chunking policy: the blend of the
        available chunks' entries for ``for_ns`` (:class:`mrest.chunks.ChunkBlend`)."""
        buf = self.outputs[self.action_stage]
        if self.chunk_blend is None:
            out = buf.latest_available_at(t_ns)
            return None if out is None else action_to_numpy(out.value)
        outs = buf.recent_available_at(t_ns, self.chunk_blend.horizon)
        return self.chunk_blend.blend(outs, t_ns if for_ns is None else for_ns)


class VirtualClockRunner:
    """Deterministic single-thread driver of a staged policy on a virtual clock (see module
    docstring); the same per-tick code as the real-time executor."""

    def __init__(self, policy: StagedPolicy, stream_specs: Mapping[str, StreamSpec],
                 latency_s: float | Mapping[str, float] | None = None, instruction: str = "",
                 buffer_seconds: float = 2.0):
        stages = resolve_latencies(tuple(policy.stages), latency_s)
        self.stepper = PolicyStepper(policy, stream_specs, stages, instruction, buffer_seconds)
        self.stages = stages
        self.records: list[TickRecord] = []
        self._next_k = {s.name: 0 for s in stages}
        self._now = -1
        """Time of the last ``step_until``; samples captured at or before it are too late."""

    @property
    def now_ns(self) -> int:
        return self._now

    def reset(self, instruction: str | None = None) -> None:
        """Start a new episode: empty buffers, tick 0, and ``policy.reset()``."""
        p = self.stepper
        self.stepper = PolicyStepper(p.policy, {n: b.spec for n, b in p.streams.items()},
                                     self.stages, p.instruction if instruction is None
                                     else instruction)
        self.records = []
        self._next_k = {s.name: 0 for s in self.stages}
        self._now = -1
        p.policy.reset()

    def observe(self, stream: str, t_ns: int, sample: Any) -> bool:
        """Record a sample; False if it was rejected (non-finite, out of order, unused)."""
        if int(t_ns) <= self._now and stream in self.stepper.streams:
            raise ValueError(
                f"stream {stream!r}: sample captured at {int(t_ns)} ns observed after the "
                f"runner already stepped to {self._now} ns; observe samples before step_until"
            )
        return self.stepper.observe(stream, t_ns, sample) is not None

    def due_ticks(self, t_ns: int) -> list[tuple[int, int, str, int]]:
        """(tau, stage order, stage, k) of every tick with ``tau <= t_ns`` not yet run."""
        due = []
        for order, st in enumerate(self.stages):
            k = self._next_k[st.name]
            while (tau := int(tick_time_ns(k, st.rate_hz))) <= t_ns:
                due.append((tau, order, st.name, k))
                k += 1
        due.sort()
        return due

    def step_until(self, t_ns: int) -> np.ndarray | None:
        """Run every due tick up to ``t_ns``; return the newest action available at ``t_ns``."""
        t_ns = int(t_ns)
        if t_ns < self._now:
            raise ValueError(f"virtual time cannot go back ({self._now} -> {t_ns} ns)")
        for _tau, _order, stage, k in self.due_ticks(t_ns):
            self.records.append(self.stepper.run_tick(stage, k))
            self._next_k[stage] = k + 1
        self._now = t_ns
        return self.stepper.action_at(t_ns)

    def records_of(self, stage: str) -> list[TickRecord]:
        return [r for r in self.records if r.stage == stage]
