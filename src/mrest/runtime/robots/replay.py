"""A robot that replays recorded sensor samples on the runtime's clock, open loop.

Useful to run a policy in real time against a recorded episode (timing, staleness, watchdog
behaviour) without a simulator: the samples go out at their recorded capture times, shifted to
the run start; commands are recorded, clipped like any robot's, and not executed.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping

import numpy as np

from mrest.runtime.clock import Clock
from mrest.runtime.robots.base import ActionLimits, Command, Robot, SampleSink, finite_action
from mrest.streams import NS_PER_S, StreamSpec

DEFAULT_LIMITS = ActionLimits((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0), 0.5)


class ReplayRobot(Robot):
    """Publishes ``samples[stream]`` at ``times_ns[stream]``; optionally loops forever."""

    def __init__(self, stream_specs: Mapping[str, StreamSpec],
                 times_ns: Mapping[str, np.ndarray], samples: Mapping[str, np.ndarray],
                 loop: bool = False, limits: ActionLimits = DEFAULT_LIMITS,
                 start_position: tuple[float, float, float] = (0.0, 0.0, 0.5),
                 control_hz: float = 75.0):
        self.stream_specs = dict(stream_specs)
        self._events = sorted((int(t), s, i) for s, ts in times_ns.items()
                              for i, t in enumerate(ts))
        if not self._events:
            raise ValueError("nothing to replay")
        self._samples = dict(samples)
        self._loop = loop
        self._span_ns = self._events[-1][0] + 1
        self.limits = limits
        self._dt_s = 1.0 / control_hz
        self._target = np.asarray(start_position, np.float64)
        self._held = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.commands: list[Command] = []
        self.rejected_actions = 0
        """Non-finite actions refused (each made the robot hold)."""
        self.silenced: set[str] = set()
        """Streams to stop publishing from now on (fault injection in tests)."""
        self.corrupt: dict[str, np.ndarray] = {}
        """stream -> value published instead of the recorded one (fault injection)."""

    @classmethod
    def periodic(cls, stream_specs: Mapping[str, StreamSpec], frames: Mapping[str, np.ndarray],
                 **kw) -> ReplayRobot:
        """Cycle ``frames[stream]`` (N, *shape) at each stream's nominal rate, forever."""
        times, samples = {}, {}
        for s, f in frames.items():
            n = round(stream_specs[s].rate_hz)  # one second of samples; the loop span
            times[s] = np.floor(np.arange(n) * (NS_PER_S / stream_specs[s].rate_hz)
                                ).astype(np.int64)
            samples[s] = np.asarray(f)[np.arange(n) % len(f)]
        robot = cls(stream_specs, times, samples, loop=True, **kw)
        robot._span_ns = NS_PER_S
        return robot

    @classmethod
    def from_dataset(cls, path: str, episode: int, streams: list[str] | None = None,
                     loop: bool = False, **kw) -> ReplayRobot:
        """Replay one episode of a recorded multi-rate store (``mrest.data.store``)."""
        from mrest.data.store import Dataset

        ds = Dataset.open(path)
        if not 0 <= episode < len(ds):
            raise IndexError(f"episode {episode} not in {path} ({len(ds)} episodes)")
        names = streams or [n for n, s in ds.streams.items() if s.kind != "action"]
        specs = {n: ds.streams[n] for n in names}
        robot = cls(specs, {n: ds.times(episode, n) for n in names},
                    {n: ds.read(episode, n) for n in names}, loop=loop, **kw)
        robot.instruction = ds.episodes[episode].instruction
        return robot

    instruction: str = ""
    """The recorded episode's instruction, when replaying a dataset."""

    def start(self, clock: Clock, sink: SampleSink) -> None:
        self._thread = threading.Thread(target=self._publish, args=(clock, sink),
                                        name="replay-robot", daemon=True)
        self._thread.start()

    def _publish(self, clock: Clock, sink: SampleSink) -> None:
        offset = clock.now_ns()
        while not self._stop.is_set():
            for t, s, i in self._events:
                if not clock.sleep_until(offset + t, self._stop):
                    return
                if s in self.silenced:
                    continue
                sample = self.corrupt.get(s, self._samples[s][i])
                sink(s, offset + t, sample)
            if not self._loop:
                return
            offset += self._span_ns

    def apply_action(self, action: np.ndarray, t_ns: int) -> Command:
        a = finite_action(action)
        with self._lock:
            if a is None:  # never move on NaN / inf: hold where it is
                self.rejected_actions += 1
                self._held = True
                a = np.zeros(1)
            if not self._held:
                self._target = self.limits.clip_target(self._target, self._target + a[:3],
                                                       self._dt_s)
            cmd = Command(t_ns, self._target.copy(), float(a[3]) if a.size > 3 else 0.0)
            self.commands.append(cmd)
        return cmd

    def hold(self) -> None:
        with self._lock:
            self._held = True

    @property
    def held(self) -> bool:
        return self._held

    def describe(self) -> dict[str, object]:
        return {"kind": "replay", "rejected_actions": self.rejected_actions}

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
