"""``SimRobot``: an MT-Coarse scene running in real time in its own thread.

The simulation thread owns the MuJoCo model and its renderer (EGL contexts are per thread). It
steps the environment with physics and the operational-space controller at ``physics_hz``
(1 kHz by default) in slices of ``1 / step_hz`` (2 ms by default), waiting for the wall clock
before each slice so that a sample is never published before its capture time; then it
publishes every sample the slice captured (cameras at 30 Hz, force-torque and proprioception at
250 Hz, each at its own rate) with capture time = sim time on the runtime's clock.

Actions are the policy's (delta TCP position per control tick + gripper). :meth:`apply_action`
queues one; the simulation thread applies it at its next slice through the environment's own
limit code (the action-space clip = speed limit, then ``CoarseSim.set_action`` = workspace box
and lead limit), so limits live in one place. :meth:`hold` freezes the target at the measured TCP.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mrest.runtime.clock import Clock
from mrest.runtime.robots.base import Command, Robot, SampleSink
from mrest.streams import StreamSpec

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass(frozen=True)
class SimRobotConfig:
    """How the simulated robot runs."""

    physics_hz: float = 1000.0
    """Physics and impedance-controller rate."""
    step_hz: float = 500.0
    """Slices per second the thread advances (and publishes) at; divides ``physics_hz``.
    Measured here (load ~4.7): force-torque delivery delay p99 14.9 ms at 250, 8.8 at 500,
    8.4 at 1000 slices/s (camera renders inside a slice dominate); 500 costs less CPU."""
    seed: int = 0
    """Episode seed (scene, objects, instruction)."""
    max_duration_s: float = 120.0
    """Longest run the simulated episode is prepared for (the env precomputes its time grid)."""
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra ``CoarseConfig`` fields (preset sizes, split, tasks, ...)."""


class SimRobot(Robot):
    """MT-Coarse in real time (see module docstring)."""

    def __init__(self, preset: str = "cpu", config: SimRobotConfig | None = None):
        from mrest.envs.suites.coarse import make_config, sensor_specs

        self.config = config or SimRobotConfig()
        c = self.config
        self.env_config = replace(make_config(preset, **c.env_overrides),
                                  physics_hz=c.physics_hz, control_hz=c.step_hz,
                                  terminate_on_success=False,
                                  episode_s=c.max_duration_s + 30.0)
        self.stream_specs: dict[str, StreamSpec] = sensor_specs(self.env_config)
        self.instruction = ""
        self._pending: np.ndarray | None = None
        self._grip = -1.0
        self._target = np.zeros(3)
        self._held = False
        self._hold_applied = False
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._prepared = threading.Event()
        self._go = threading.Event()
        self._clock: Clock | None = None
        self._sink: SampleSink | None = None
        self._errors: list[str] = []
        self._thread: threading.Thread | None = None
        self.env: Any = None
        self.steps = 0
        """Slices simulated so far."""
        self.late_slices = 0
        """Slices that started after their wall-clock time (the simulation fell behind)."""

    @classmethod
    def for_policy(cls, policy: Any, suite: Mapping[str, Any] | None = None, seed: int = 0,
                   **kw: Any) -> SimRobot:
        """A sim whose camera sizes match the streams the policy was trained on."""
        task = dict((suite or {}).get("task_config", {}))
        overrides: dict[str, Any] = {}
        for name, key in (("third_person_rgb", "third_person_size"),
                          ("wrist_rgb", "wrist_size")):
            spec = getattr(policy, "streams", {}).get(name)
            if spec is not None:
                overrides[key] = tuple(spec.shape[:2])
        for key in ("split", "tasks", "robot_visual"):
            if key in task:
                overrides[key] = tuple(task[key]) if key == "tasks" else task[key]
        return cls(str(task.get("preset", "cpu")),
                   SimRobotConfig(seed=seed, env_overrides=overrides, **kw))

    # ---------------------------------------------------------------- thread

    def prepare(self) -> None:
        """Build the scene and reset the episode in the simulation thread (takes seconds)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim-robot", daemon=True)
            self._thread.start()
        if not self._prepared.wait(timeout=300.0):
            self._errors.append("simulation was not built within 300 s")

    def start(self, clock: Clock, sink: SampleSink) -> None:
        self.prepare()
        self._clock, self._sink = clock, sink
        self._go.set()
        if not self._ready.wait(timeout=30.0):
            self._errors.append("simulation did not start within 30 s")

    def _run(self) -> None:
        try:
            self._simulate()
        except Exception as e:  # reported through errors(); the watchdog trips on it
            self._errors.append(f"simulation raised {type(e).__name__}: {e}")
        finally:
            self._prepared.set()
            self._ready.set()
            if self.env is not None:
                self.env.close()

    def _simulate(self) -> None:
        from mrest.envs.suites.coarse import CoarseEnv

        env = CoarseEnv(config=self.env_config)
        self.env = env
        obs, info = env.reset(seed=self.config.seed)
        self.instruction = info["instruction"]
        sim = env.sim
        self._target = sim.target.copy()
        self._prepared.set()
        while not self._go.wait(timeout=0.1):
            if self._stop.is_set():
                return
        clock, sink = self._clock, self._sink
        offset = clock.now_ns()
        self._publish(obs, offset, sink)
        self._ready.set()
        low, high = env.action_space.low, env.action_space.high
        while not self._stop.is_set():
            t_next = offset + int(env.time_ns + round(1e9 / self.config.step_hz))
            if clock.now_ns() > t_next:
                self.late_slices += 1
            if not clock.sleep_until(t_next, self._stop):
                return
            action = np.array([0.0, 0.0, 0.0, self._grip], np.float32)
            if self._held:
                if not self._hold_applied:
                    sim.target = sim.data.site_xpos[sim.h.tcp_site].copy()
                    self._hold_applied = True
            else:
                pending, self._pending = self._pending, None
                if pending is not None:
                    action = np.clip(pending.astype(np.float32), low, high)
                    self._grip = float(action[3])
            obs, *_ = env.step(action)
            self._target = sim.target.copy()
            self.steps += 1
            self._publish(obs, offset, sink)

    @staticmethod
    def _publish(obs: dict[str, dict[str, Any]], offset: int, sink: SampleSink) -> None:
        events = [(int(o["t_ns"][i]), name, o["data"][i])
                  for name, o in obs.items() for i in range(int(o["n"]))]
        for t, name, sample in sorted(events, key=lambda e: e[0]):
            sink(name, offset + t, sample)

    # ---------------------------------------------------------------- commands

    def apply_action(self, action: np.ndarray, t_ns: int) -> Command:
        a = np.asarray(action, np.float32).reshape(-1)
        if not self._held:
            self._pending = a.copy()
        return Command(t_ns, self._target.copy(), float(a[3]) if a.size > 3 else self._grip)

    def hold(self) -> None:
        self._held = True

    @property
    def held(self) -> bool:
        return self._held

    def tcp_position(self) -> np.ndarray | None:
        """Measured TCP position (m), or None before the simulation started."""
        if self.env is None:
            return None
        sim = self.env.sim
        return sim.data.site_xpos[sim.h.tcp_site].copy()

    def errors(self) -> list[str]:
        return list(self._errors)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
