"""One simulated episode with the policy on the virtual clock of the shared schedule.

Every control step: feed the samples the environment captured since the last step (each with
its capture time) to a :class:`~mrest.runtime.stepper.VirtualClockRunner`, step the runner to
the current sim time (every stage ticks at its own rate, by the rule of :mod:`mrest.schedule`),
and send the newest action available at that time. Before the first action exists (possible in
the latency-aware setting) the environment gets its neutral "hold" action.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrest.policy_api import StagedPolicy
from mrest.runtime.stepper import TickRecord, VirtualClockRunner
from mrest.streams import NS_PER_S, StreamSpec

LatencySetting = float | Mapping[str, float] | None
"""None = the policy's stage latencies (0 = ideal); float or stage -> seconds otherwise."""


@dataclass
class EpisodeResult:
    """The outcome of one rollout (what goes into ``eval.json``)."""

    task: str
    """Task name within the suite."""
    index: int
    """Episode index within the task."""
    seed: int
    """Environment reset seed."""
    instruction: str
    """Language instruction the policy was given."""
    success: bool
    """The environment's success test at the end of the episode."""
    duration: float
    """Simulated seconds the episode lasted."""
    steps: int
    """Control steps taken."""

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "index": self.index, "seed": self.seed,
                "instruction": self.instruction, "success": bool(self.success),
                "duration": float(self.duration), "steps": int(self.steps)}


@dataclass
class EpisodeTrace:
    """What a video needs: camera samples with capture times and the runner's tick records."""

    streams: dict[str, list[tuple[int, np.ndarray]]] = field(default_factory=dict)
    """stream -> [(capture t_ns, sample)] for the recorded (camera) streams, in time order."""
    records: list[TickRecord] = field(default_factory=list)
    """Every stage tick of the episode, in execution order."""
    stages: list[str] = field(default_factory=list)
    """Stage names, upstream first."""
    end_ns: int = 0
    """Sim time at the end of the episode."""


def new_samples(obs: Mapping[str, Any], streams: Mapping[str, StreamSpec]
                ) -> Iterator[tuple[str, int, np.ndarray]]:
    """(stream, capture t_ns, sample) of every new sample in one observation, per stream in
    time order.

    Layout (see ``mrest.envs.base``): ``obs[stream]`` holds ``data`` (max_n, *shape) and
    ``t_ns`` (max_n,) padded to a fixed max_n, with ``n`` valid entries first. Streams without
    an entry (the ``action`` stream) are skipped.
    """
    for name in streams:
        entry = obs.get(name)
        if entry is None:
            continue
        times = np.asarray(entry["t_ns"], dtype=np.int64).reshape(-1)
        data = np.asarray(entry["data"])
        n = int(entry["n"])
        for i in range(n):
            yield name, int(times[i]), data[i]


def sim_time_ns(env: Any) -> int:
    """Sim time of the environment's next control tick (the observation so far holds every
    sample captured at or before it), in integer nanoseconds."""
    return int(env.unwrapped.time_ns)


def hold_action(env: Any) -> np.ndarray:
    """The action that keeps the robot where it is (used before the first policy action)."""
    u = env.unwrapped
    if hasattr(u, "hold_action"):
        return np.asarray(u.hold_action(), dtype=np.float32)
    return np.zeros(env.action_space.shape, dtype=np.float32)


def run_episode(env: Any, policy: StagedPolicy, task: str, index: int, seed: int,
                latency_s: LatencySetting = None, max_steps: int | None = None,
                record_trace: bool = False, trace_streams: tuple[str, ...] = (),
                on_action: Callable[[Any, Any], None] | None = None
                ) -> tuple[EpisodeResult, EpisodeTrace | None]:
    """Roll out one episode; return its result and, with ``record_trace``, every tick record
    plus the samples of ``trace_streams`` (for videos and timelines). ``on_action(env,
    action)`` is called before each action is applied (diagnostics that read the simulator
    beside the policy)."""
    obs, _info = env.reset(seed=int(seed))
    u = env.unwrapped
    specs: dict[str, StreamSpec] = dict(u.stream_specs)
    runner = VirtualClockRunner(policy, specs, latency_s=latency_s, instruction=u.instruction)
    policy.reset()
    trace = EpisodeTrace(stages=[s.name for s in runner.stages]) if record_trace else None
    steps, done = 0, False
    while not done and (max_steps is None or steps < max_steps):
        _feed(runner, obs, specs, trace, trace_streams)
        action = runner.step_until(sim_time_ns(env))
        if action is None:
            action = hold_action(env)
        if on_action is not None:
            on_action(env, action)
        obs, _r, terminated, truncated, _info = env.step(action)
        steps += 1
        done = bool(terminated or truncated)
    end_ns = sim_time_ns(env)
    if trace is not None:
        _feed(runner, obs, specs, trace, trace_streams, observe=False)
        trace.records = list(runner.records)
        trace.end_ns = end_ns
    result = EpisodeResult(task, index, int(seed), str(u.instruction), bool(u.is_success()),
                           end_ns / NS_PER_S, steps)
    return result, trace


def _feed(runner: VirtualClockRunner, obs: Mapping[str, Any], specs: Mapping[str, StreamSpec],
          trace: EpisodeTrace | None, trace_streams: tuple[str, ...],
          observe: bool = True) -> None:
    for stream, t_ns, sample in new_samples(obs, specs):
        if observe:
            runner.observe(stream, t_ns, sample)
        if trace is not None and stream in trace_streams:
            trace.streams.setdefault(stream, []).append((t_ns, np.array(sample)))
