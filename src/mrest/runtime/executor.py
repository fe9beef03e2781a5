"""The real-time executor: one thread per stage on the wall clock, a watchdog thread, a robot.

Each stage thread sleeps until its tick ``tau_k`` (clock zero = run start, the same zero as the
robot's capture times), runs :meth:`PolicyStepper.run_tick` -- the same code as the virtual
clock -- and, for the last stage, sends the action to the robot. A tick that finishes after the
next tick was due is a deadline miss; the stage then runs the newest due tick and skips the
older ones (counted), so a slow stage never builds a backlog and the fast stage never waits for
it: downstream stages read whatever output is *available* at their tick.

Threading on a small CPU: every stage thread sets torch intra-op threads to 1
(``ExecutorConfig.intra_op_threads``), so a large slow model cannot grab every core and starve
the fast loop; torch releases the GIL inside its kernels, so the stages run in parallel. The
interpreter's GIL switch interval is lowered (``gil_switch_interval_s``) while running so a
waking fast thread gets the GIL quickly from a thread busy in Python code.

Precision (``ExecutorConfig.precision``): the policy is wrapped in a
:class:`~mrest.runtime.precision.PrecisionPolicy`; with ``bf16`` the slow and mid stages compute
in bfloat16 (about 2x faster on CPUs with AMX / AVX512-bf16) and publish float32, the fast
stage is untouched; ``auto`` (the CLI's default) picks bf16 only where the hardware computes it
natively. ``settings()["precision"]`` records the choice, why, the CPU model and its flags.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mrest.policy_api import StagedPolicy
from mrest.runtime.clock import WallClock
from mrest.runtime.metrics import RunMetrics
from mrest.runtime.precision import PrecisionConfig, with_precision
from mrest.runtime.recording import RunTap
from mrest.runtime.robots.base import Robot
from mrest.runtime.scheduling import frozen_heap, lower_thread_priority, realtime_thread
from mrest.runtime.stepper import NonFiniteOutput, PolicyStepper, action_to_numpy
from mrest.runtime.watchdog import Trip, Watchdog, WatchdogConfig
from mrest.schedule import num_ticks, tick_time_ns
from mrest.stage_chain import override_chain, rate_changes
from mrest.streams import StageSpec, StreamKind

STOP_POLL_S = 0.05
"""Longest the main loop waits before it looks again for an :meth:`Executor.interrupt`."""
_STOP_SIGNAL_DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
"""The signals a run takes over while it runs, each only while it has Python's default."""


@dataclass(frozen=True)
class ExecutorConfig:
    """How the real-time runtime runs a policy."""

    rates_hz: dict[str, float] = field(default_factory=dict)
    """Per-stage rate overrides (e.g. ``{"fast": 200.0}``); others keep the policy's rates."""
    intra_op_threads: int = 1
    """torch intra-op threads set in every stage thread (1: stages do not starve each other)."""
    gil_switch_interval_s: float = 0.0005
    """``sys.setswitchinterval`` while running (Python's default is 5 ms)."""
    buffer_seconds: float = 2.0
    """How much history every stream ring buffer keeps."""
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    """When to trip and hold."""
    required_streams: tuple[str, ...] | None = None
    """Streams whose staleness trips the watchdog; default every stream a stage reads."""
    status_interval_s: float = 0.5
    """How often the status callback is called."""
    background_nice: int = 0
    """Added to the OS niceness of every stage thread except the action stage (Linux, >= 0
    needs no privileges): lets the fast loop preempt the big models on a saturated CPU."""
    precision: PrecisionConfig = field(default_factory=PrecisionConfig)
    """Inference precision of the heavy stages (default fp32 everywhere, channels_last conv
    weights); bf16 casts the slow and mid stages' weights in place (see
    :mod:`mrest.runtime.precision`)."""
    action_rt_priority: int = 0
    """SCHED_FIFO priority (1-99) of the action stage thread, 0 = normal scheduling. The
    kernel then runs the fast loop the moment its sleep ends, ahead of every ordinary thread
    of this and other processes (the usual practice for robot control loops; the loop uses a
    few % of a core). Needs CAP_SYS_NICE or an rtprio limit; where refused the run goes on at
    normal priority and ``settings["action_rt_priority_applied"]`` says so."""
    warmup_ticks: int = 2
    """Untimed ticks of every stage on zero samples before the clock starts (the first forward
    passes allocate and pick kernels, and can take many times a normal tick)."""


@dataclass
class RunResult:
    """What a run did."""

    duration_s: float
    metrics: RunMetrics
    trip: Trip | None
    interrupted: bool
    rejected_nonfinite: dict[str, int]
    rejected_out_of_order: dict[str, int]
    stages: tuple[StageSpec, ...]
    settings: dict[str, Any] = field(default_factory=dict)
    """How it ran: precision, intra-op threads, GIL switch interval."""

    def summary(self, per_action: bool = True) -> dict[str, Any]:
        out = self.metrics.summary(self.duration_s, per_action)
        out["trip"] = None if self.trip is None else self.trip.to_dict()
        out["interrupted"] = self.interrupted
        out["rejected_nonfinite"] = self.rejected_nonfinite
        out["rejected_out_of_order"] = self.rejected_out_of_order
        out["rejected_nonfinite_outputs"] = {s: c["nonfinite_outputs"]
                                             for s, c in out["stages"].items()}
        out["stage_specs"] = [s.to_dict() for s in self.stages]
        out["settings"] = self.settings
        return out


StatusCallback = Callable[[float, "Executor"], None]


def stream_readers(stages: tuple[StageSpec, ...]) -> dict[str, tuple[str, float]]:
    """stream -> (name, rate) of the fastest stage that reads it (the watchdog's staleness
    limits are derived from it)."""
    out: dict[str, tuple[str, float]] = {}
    for st in stages:
        for s in st.streams:
            if s not in out or st.rate_hz > out[s][1]:
                out[s] = (st.name, st.rate_hz)
    return out


class Executor:
    """Runs a staged policy against a robot in real time (see module docstring)."""

    def __init__(self, policy: StagedPolicy, robot: Robot,
                 config: ExecutorConfig | None = None, instruction: str = "",
                 tap: RunTap | None = None):
        self.config = config or ExecutorConfig()
        self.tap = tap
        """Keeps every published sample and sent action for a recording made after the run
        (``mrest run --rerun``); None = keep nothing."""
        stages = override_chain(policy.stages, self.config.rates_hz)
        self.rate_warnings = rate_changes(policy.stages, stages)
        """One line per stage deployed at another rate than it was trained at."""
        self.robot = robot
        self.clock = WallClock()
        self.policy = with_precision(policy, self.config.precision, robot.stream_specs,
                                     instruction)
        self.stepper = PolicyStepper(self.policy, robot.stream_specs, stages, instruction,
                                     self.config.buffer_seconds, check_finite=True)
        acts = [sp.shape for sp in policy.streams.values() if sp.kind == StreamKind.ACTION]
        self._action_size = int(np.prod(acts[0])) if len(acts) == 1 else None
        """Elements of one action (the policy's action stream); anything else never reaches
        the robot (e.g. an action chunk that a wrapper failed to blend)."""
        self.stages = stages
        self.metrics = RunMetrics({s.name: s.rate_hz for s in stages}, stages[-1].name)
        self.watchdog = Watchdog(self.config.watchdog, self.stepper.streams,
                                 self.config.required_streams, readers=stream_readers(stages))
        self._stop = threading.Event()
        self._interrupted = False
        self.stop_signal: int | None = None
        """The signal (SIGINT, SIGTERM) that interrupted the last run, if one did."""
        self._threads: list[threading.Thread] = []
        self._rt_applied = False

    # ---------------------------------------------------------------- threads

    def _trip(self, trip: Trip | None) -> None:
        if trip is not None:
            self.robot.hold()
            self._stop.set()

    def _stage_loop(self, spec: StageSpec) -> None:
        torch.set_num_threads(self.config.intra_op_threads)
        is_action = spec.name == self.stepper.action_stage
        if self.config.background_nice and not is_action:
            lower_thread_priority(self.config.background_nice)
        if is_action and self.config.action_rt_priority > 0:
            self._rt_applied = realtime_thread(self.config.action_rt_priority)
        k = 0
        while True:
            if not self.clock.sleep_until(int(tick_time_ns(k, spec.rate_hz)), self._stop):
                return
            try:
                rec = self.stepper.run_tick(spec.name, k, self.clock.now_ns)
                if is_action and not self._stop.is_set():
                    newest = self.stepper.outputs[spec.name].newest()
                    assert newest is not None and newest.k == k
                    action = (action_to_numpy(newest.value) if self.stepper.chunk_blend is None
                              else self.stepper.action_at(newest.avail_ns, newest.tick_ns))
                    if not np.isfinite(action).all():  # e.g. overflow in the float32 cast
                        raise NonFiniteOutput(spec.name, k)
                    if self._action_size is not None and action.size != self._action_size:
                        raise ValueError(f"stage {spec.name!r} gave an action of "
                                         f"{action.size} values, the policy's action stream "
                                         f"has {self._action_size}")
                    sent_ns = self.clock.now_ns()
                    self.robot.apply_action(action, sent_ns)
                    if self.tap is not None:
                        self.tap.action(sent_ns, action)
            except NonFiniteOutput as e:  # rejected, counted, never sent: hold and report
                self.metrics.add_nonfinite(spec.name)
                self._trip(self.watchdog.note_nonfinite(spec.name, str(e), self.clock.now_ns()))
                return
            except Exception as e:  # any stage fault: hold and report
                self._trip(self.watchdog.note_error(spec.name, e, self.clock.now_ns()))
                return
            missed = rec.end_ns > int(tick_time_ns(k + 1, spec.rate_hz))
            nxt = max(k + 1, num_ticks(spec.rate_hz, rec.end_ns) - 1)
            self.metrics.add(rec, missed, nxt - k - 1)
            self._trip(self.watchdog.note_tick(spec.name, missed, rec.end_ns))
            k = nxt

    def _watchdog_loop(self) -> None:
        period = round(1e9 / self.config.watchdog.check_hz)
        t = 0
        while self.clock.sleep_until(t, self._stop):
            now = self.clock.now_ns()
            self._trip(self.watchdog.check_streams(now))
            errs = self.robot.errors()
            if errs:
                self._trip(self.watchdog._set(Trip("robot_error", "robot", errs[0], now)))
            t = now + period

    # ---------------------------------------------------------------- run

    def warmup(self) -> None:
        """Run every stage a few times on zero samples, outside the real-time run."""
        p = self.stepper
        scratch = PolicyStepper(p.policy, {n: b.spec for n, b in p.streams.items()},
                                self.stages, p.instruction)
        for name, buf in scratch.streams.items():
            scratch.observe(name, 0, np.zeros(buf.spec.shape, buf.spec.dtype))
        for k in range(self.config.warmup_ticks):
            for st in self.stages:
                scratch.run_tick(st.name, k)
        p.policy.reset()

    def request_stop(self) -> None:
        self._stop.set()

    def interrupt(self, signum: int | None = None) -> None:
        """Stop the run as Ctrl-C does (``RunResult.interrupted``; ``stop_signal`` records the
        first signal that asked). Safe in a signal handler: it takes no lock (the handler runs
        on the main thread, which may hold the stop event's); the main loop sees it within
        ``STOP_POLL_S``."""
        if signum is not None and self.stop_signal is None:
            self.stop_signal = signum
        self._interrupted = True

    @contextlib.contextmanager
    def _signals_interrupt(self) -> Iterator[None]:
        """Inside, Ctrl-C (SIGINT) and SIGTERM (``kill``, systemd, docker stop) call
        :meth:`interrupt` instead of raising KeyboardInterrupt or ending the process: raised
        inside ``Event.wait`` the exception can leave the event's lock released twice, and the
        run then ended in RuntimeError without its metrics. A second signal cannot cut the
        clean-up. A signal that is ignored or has a handler of its own is left alone."""
        taken: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():  # handlers live there only
            for sig, default in _STOP_SIGNAL_DEFAULTS.items():
                if signal.getsignal(sig) is default:
                    taken[sig] = signal.signal(sig, lambda signum, frame: self.interrupt(signum))
        try:
            yield
        finally:
            for sig, old in taken.items():
                signal.signal(sig, old)

    def run(self, duration_s: float, on_status: StatusCallback | None = None) -> RunResult:
        """Run for ``duration_s`` (or until a trip / :meth:`request_stop` / Ctrl-C)."""
        old_switch = sys.getswitchinterval()
        interrupted = False
        end_ns = round(duration_s * 1e9)
        started = False
        heap = contextlib.ExitStack()
        self._interrupted = False
        self.stop_signal = None
        try:
            heap.enter_context(self._signals_interrupt())
            torch.set_num_threads(self.config.intra_op_threads)
            self.robot.prepare()
            self.warmup()
            heap.enter_context(frozen_heap())  # after warm-up: its allocations are long-lived too
            if self._interrupted:  # Ctrl-C during the warm-up: the robot never starts
                raise KeyboardInterrupt
            sys.setswitchinterval(self.config.gil_switch_interval_s)
            self.clock.restart()
            started = True
            sink = self.stepper.observe
            self.robot.start(self.clock, sink if self.tap is None else self.tap.wrap(sink))
            self._threads = [threading.Thread(target=self._stage_loop, args=(s,),
                                              name=f"stage-{s.name}", daemon=True)
                             for s in self.stages]
            self._threads.append(threading.Thread(target=self._watchdog_loop,
                                                  name="watchdog", daemon=True))
            for t in self._threads:
                t.start()
            next_status_s = self.config.status_interval_s
            while (not self._stop.is_set() and not self._interrupted
                   and self.clock.now_ns() < end_ns):
                self._stop.wait(min(STOP_POLL_S, max(0.0, (end_ns - self.clock.now_ns()) / 1e9)))
                now_s = self.clock.now_ns() / 1e9
                if on_status is not None and now_s >= next_status_s:
                    on_status(now_s, self)
                    next_status_s = now_s + self.config.status_interval_s
        except KeyboardInterrupt:
            interrupted = True
        finally:
            elapsed = min(self.clock.now_ns(), end_ns) / 1e9 if started else 0.0
            self._stop.set()
            self.robot.hold()  # whatever stopped the run, the last command is "stay put"
            for t in self._threads:
                t.join(timeout=10.0)
            self.robot.stop()
            sys.setswitchinterval(old_switch)
            heap.close()
        bufs = self.stepper.streams
        return RunResult(
            duration_s=elapsed, metrics=self.metrics, trip=self.watchdog.trip,
            interrupted=interrupted or self._interrupted,
            rejected_nonfinite={s: b.rejected_nonfinite for s, b in bufs.items()},
            rejected_out_of_order={s: b.rejected_out_of_order for s, b in bufs.items()},
            stages=self.stages, settings=self.settings(),
        )

    def settings(self) -> dict[str, Any]:
        """JSON-able: the settings that shape timing (recorded with the metrics)."""
        return {"precision": self.policy.describe(),
                "intra_op_threads": self.config.intra_op_threads,
                "gil_switch_interval_s": self.config.gil_switch_interval_s,
                "background_nice": self.config.background_nice,
                "action_rt_priority": self.config.action_rt_priority,
                "action_rt_priority_applied": self._rt_applied,
                "robot": self.robot.describe()}

    def status_line(self, t_s: float) -> str:
        """One line: achieved rate per stage, fast-loop lateness, misses, rejects, trip."""
        parts = [f"t={t_s:6.1f}s"]
        for s in self.stages:
            recs = self.metrics.of(s.name)
            parts.append(f"{s.name} {len(recs) / max(t_s, 1e-9):6.1f}Hz")
        c = self.metrics.counters
        parts.append("miss " + "/".join(str(c[s.name].deadline_misses) for s in self.stages))
        rej = sum(b.rejected_nonfinite for b in self.stepper.streams.values())
        bad = sum(c[s.name].nonfinite_outputs for s in self.stages)
        parts.append(f"rejected {rej}" + (f" (+{bad} non-finite outputs)" if bad else ""))
        if self.watchdog.trip is not None:
            parts.append(f"TRIPPED: {self.watchdog.trip.cause} ({self.watchdog.trip.source})")
        return " | ".join(parts)
