"""Gymnasium base class for suites whose sensors each run at their own native rate.

Time
----
Physics runs on a grid ``t_n = tick_time_ns(n, physics_hz)``; ``step()`` advances one control
tick ``tau_k = tick_time_ns(k, control_hz)`` (see :mod:`mrest.schedule`). The action given to
``step()`` number ``k`` is applied from the first physics step at or after ``tau_k`` until
``tau_{k+1}``. A stream with rate ``r`` takes sample ``j`` at the first grid time at or after
``tick_time_ns(j, r)`` and records that grid time as its capture time (int64 ns of sim time from
episode start). With the default rates (physics 750 Hz, control 75 Hz, cameras 30 Hz, force-torque
and proprioception 250 Hz) every nominal time lies exactly on the grid, so capture times are the
nominal ones. A sample describes the state at its capture time, before any later action acts.

Observation layout
------------------
``reset()`` returns one sample of every sensor stream, captured at t = 0. ``step(action)``
returns, per sensor stream, every sample captured in ``(tau_k, tau_{k+1}]`` -- exactly what the
schedule rule lets a stage ticking at ``tau_{k+1}`` read. Shapes are fixed (for
``check_env`` and vectorised wrappers); samples are padded to the most a tick can carry::

    obs[stream] = {
        "data": (max_n, *shape) samples, oldest first; rows >= n are zeros,
        "t_ns": (max_n,) int64 capture times; entries >= n are -1,
        "n":    int, number of valid samples (0 for a camera on most ticks),
    }

The ``action`` stream is listed in :attr:`MultiRateEnv.stream_specs` (the store records it, at
``t_ns = tau_k``) but is not part of the observation.

Subclasses implement the physics and the task (see the abstract methods below); this class owns
the clock, the sampling, the observation layout, termination and the suite metadata.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import asdict, is_dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from mrest.schedule import num_ticks, tick_time_ns
from mrest.streams import StageSpec, StreamKind, StreamSpec

PAD_T_NS = -1
"""Capture time of padding rows in an observation."""


def max_samples_per_tick(rate_hz: float, control_hz: float, physics_hz: float) -> int:
    """Most samples of a ``rate_hz`` stream that can fall in one control interval."""
    per_tick = rate_hz / control_hz
    aligned = (physics_hz / rate_hz).is_integer() and (physics_hz / control_hz).is_integer()
    return math.ceil(per_tick) + (0 if aligned else 1)


def stream_space(spec: StreamSpec, max_n: int) -> gym.spaces.Dict:
    """The observation space of one stream (see the module docstring)."""
    if spec.dtype == "uint8":
        data = gym.spaces.Box(0, 255, (max_n, *spec.shape), np.uint8)
    else:
        data = gym.spaces.Box(-np.inf, np.inf, (max_n, *spec.shape), np.dtype(spec.dtype))
    return gym.spaces.Dict({
        "data": data,
        "t_ns": gym.spaces.Box(PAD_T_NS, np.iinfo(np.int64).max, (max_n,), np.int64),
        "n": gym.spaces.Discrete(max_n + 1),
    })


class Expert(Protocol):
    """A scripted policy on privileged state, acting at the control rate."""

    def reset(self, env: MultiRateEnv) -> None:
        """Start a new episode of ``env`` (called after ``env.reset``)."""
        ...

    def act(self, env: MultiRateEnv) -> np.ndarray:
        """The action for the current control tick, from ``env.privileged_state()``."""
        ...


class _StreamBuffer:
    """Samples of one stream collected during one control tick."""

    def __init__(self, spec: StreamSpec, max_n: int):
        self.spec = spec
        self.data = np.zeros((max_n, *spec.shape), dtype=spec.dtype)
        self.t_ns = np.full(max_n, PAD_T_NS, dtype=np.int64)
        self.n = 0

    def clear(self) -> None:
        if self.n:  # most ticks carry no camera frame: nothing to clear
            self.data[: self.n] = 0
            self.t_ns[: self.n] = PAD_T_NS
            self.n = 0

    def add(self, t_ns: int, sample: np.ndarray) -> None:
        if self.n >= self.t_ns.shape[0]:
            raise RuntimeError(f"stream {self.spec.name!r}: more samples in one tick than the "
                               f"{self.t_ns.shape[0]} the observation space allows")
        self.data[self.n] = sample
        self.t_ns[self.n] = t_ns
        self.n += 1

    def as_obs(self) -> dict[str, Any]:
        return {"data": self.data.copy(), "t_ns": self.t_ns.copy(), "n": int(self.n)}


class MultiRateEnv(gym.Env):
    """A control-rate Gymnasium env whose sensors are sampled at their native rates."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}

    suite_name: str = "base"
    suite_version: str = "0"
    default_env_id: str | None = None
    """Gymnasium id reported in the metadata when the env was built without ``gym.make``."""
    config_type: type | None = None
    """The dataclass of the env's ``config=`` argument, whose ``asdict`` form is the recorded
    ``task_config`` (``mrest.envs.suites.make_env_from_record`` rebuilds it); None = the env
    cannot be rebuilt from a record."""

    def __init__(self, sensor_specs: dict[str, StreamSpec], action_spec: StreamSpec,
                 action_space: gym.spaces.Box, control_hz: float, physics_hz: float,
                 episode_s: float, terminate_on_success: bool = True,
                 render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if physics_hz < control_hz:
            raise ValueError("physics_hz must be >= control_hz")
        self.render_mode = render_mode
        self.control_hz, self.physics_hz = float(control_hz), float(physics_hz)
        self.episode_s = float(episode_s)
        self.terminate_on_success = terminate_on_success
        self.sensor_specs = dict(sensor_specs)
        self.stream_specs: dict[str, StreamSpec] = {**self.sensor_specs,
                                                    action_spec.name: action_spec}
        self._max_n = {name: max_samples_per_tick(s.rate_hz, control_hz, physics_hz)
                       for name, s in self.sensor_specs.items()}
        self.observation_space = gym.spaces.Dict({
            name: stream_space(s, max(self._max_n[name], 1))
            for name, s in self.sensor_specs.items()})
        self.action_space = action_space
        self._buffers = {n: _StreamBuffer(s, max(self._max_n[n], 1))
                         for n, s in self.sensor_specs.items()}
        self._n = 0  # physics grid index of the current state
        self._k = 0  # index of the next control tick
        self._sampled_n = -1  # last grid index whose due samples were taken
        self._fresh = False  # derived quantities (kinematics, sensors) are current
        self.max_ticks = int(round(self.episode_s * self.control_hz))
        # Grid times of a whole episode (plus margin), computed once with the exact rule.
        n_grid = int(math.ceil(self.episode_s * self.physics_hz)) + int(
            math.ceil(self.physics_hz / self.control_hz)) + 2
        self._grid_t = [int(t) for t in tick_time_ns(np.arange(n_grid), self.physics_hz)]
        self._tick_t = [int(t) for t in tick_time_ns(np.arange(self.max_ticks + 2),
                                                     self.control_hz)]
        # Which streams sample at each grid point of an episode (most points: none): sample j
        # at the first grid time >= its nominal time (same rule as _streams_due, vectorised).
        self._due: list[list[str]] = [[] for _ in range(n_grid)]
        grid = np.asarray(self._grid_t, dtype=np.int64)
        for name, spec in self.sensor_specs.items():
            nominal = tick_time_ns(np.arange(num_ticks(spec.rate_hz, int(grid[-1]))),
                                   spec.rate_hz)
            for n in np.unique(np.searchsorted(grid, np.asarray(nominal), side="left")):
                self._due[int(n)].append(name)

    # ------------------------------------------------------------------ subclass hooks

    @abstractmethod
    def _new_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        """Sample a task and scene and put the physics in its t = 0 state."""

    @abstractmethod
    def _set_action(self, action: np.ndarray) -> None:
        """Hold ``action`` (already validated) until the next control tick."""

    @abstractmethod
    def _physics_step(self, fresh: bool) -> None:
        """Advance the physics by one step, running the low-level controller first.

        After it returns, derived quantities (kinematics, sensor data, anything :meth:`_read`
        uses) must describe the state *at the start* of the step (MuJoCo's ``mj_step1``/
        ``mj_step2`` split gives exactly that). ``fresh`` says they already were current before
        the step (so ``mj_step1`` may be skipped).
        """

    @abstractmethod
    def _refresh(self) -> None:
        """Make derived quantities describe the current state (e.g. ``mj_forward``)."""

    @abstractmethod
    def _read(self, stream: str) -> np.ndarray:
        """One sample of sensor ``stream`` from the current derived quantities."""

    @abstractmethod
    def is_success(self) -> bool:
        """Whether the task of the current episode is achieved now."""

    @abstractmethod
    def privileged_state(self) -> dict[str, Any]:
        """Simulator state an expert may use (object poses, targets, ...)."""

    @abstractmethod
    def default_stages(self) -> tuple[StageSpec, ...]:
        """The suite's default policy stage specs (slow / mid / fast)."""

    @abstractmethod
    def _render_frame(self) -> np.ndarray:
        """An RGB frame for ``render()`` (H, W, 3) uint8."""

    instruction: str = ""
    task: str = ""
    split: str = "train"

    def _after_tick(self) -> None:
        """Called once per control tick after the physics advanced (privileged bookkeeping)."""

    def task_config(self) -> dict[str, Any]:
        """JSON-able configuration of the suite (overridden by suites with a config object)."""
        cfg = getattr(self, "cfg", None)
        return asdict(cfg) if is_dataclass(cfg) else {}

    def episode_meta(self) -> dict[str, Any]:
        """JSON-able description of the current episode (task, objects, seed, ...)."""
        return {"task": self.task, "split": self.split, "instruction": self.instruction}

    # ------------------------------------------------------------------ the clock

    def grid_time_ns(self, n: int) -> int:
        """Time of physics grid point ``n`` (``tick_time_ns(n, physics_hz)``)."""
        if n < len(self._grid_t):
            return self._grid_t[n]
        return int(tick_time_ns(n, self.physics_hz))

    @property
    def time_ns(self) -> int:
        """Sim time of the next control tick (the tick the next action acts from)."""
        if self._k < len(self._tick_t):
            return self._tick_t[self._k]
        return int(tick_time_ns(self._k, self.control_hz))

    def _streams_due(self, n: int) -> list[str]:
        """Streams with a nominal sample time in ``(t_{n-1}, t_n]`` (sampled at grid ``n``)."""
        t, t_prev = self.grid_time_ns(n), self.grid_time_ns(n - 1) if n > 0 else -1
        return [name for name, s in self.sensor_specs.items()
                if num_ticks(s.rate_hz, t) > num_ticks(s.rate_hz, t_prev)]

    def _sample_due(self) -> None:
        """Take every sample due at the current grid time ``t_n``."""
        n = self._n
        if n <= self._sampled_n:
            return
        due = self._due[n] if n < len(self._due) else self._streams_due(n)
        if due:
            t = self.grid_time_ns(n)
            for name in due:
                self._buffers[name].add(t, self._read(name))
        self._sampled_n = n

    def _advance_to(self, t_end_ns: int) -> None:
        """Run physics steps that start before ``t_end_ns``; sample everything ``<= t_end_ns``."""
        physics_step, sample_due, grid_time = self._physics_step, self._sample_due, \
            self.grid_time_ns  # bound once: this loop runs ~750 times per simulated second
        while grid_time(self._n) < t_end_ns:
            physics_step(self._fresh)
            # Derived quantities now describe grid n (the start of the step just taken).
            sample_due()
            self._n += 1
            self._fresh = False
        if grid_time(self._n) <= t_end_ns and self._sampled_n < self._n:
            self._refresh()
            self._fresh = True
            sample_due()

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._new_episode(self.np_random, dict(options or {}))
        self._n, self._k, self._sampled_n = 0, 0, -1
        for buf in self._buffers.values():
            buf.clear()
        self._refresh()
        self._fresh = True
        self._sample_due()
        obs = self._collect_obs()
        return obs, self._info(False)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.isfinite(action).all():
            raise ValueError(f"non-finite action {action}")
        # == np.clip (for finite values), without its ~2 us Python wrapper
        action = np.minimum(np.maximum(action, self.action_space.low), self.action_space.high)
        self._set_action(action)
        self._k += 1
        self._advance_to(self.time_ns)
        self._after_tick()
        obs = self._collect_obs()
        success = self.is_success()
        terminated = bool(success and self.terminate_on_success)
        truncated = bool(self._k >= self.max_ticks and not terminated)
        return obs, float(success), terminated, truncated, self._info(success)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render_frame()

    def _collect_obs(self) -> dict[str, dict[str, Any]]:
        obs = {name: buf.as_obs() for name, buf in self._buffers.items()}
        for buf in self._buffers.values():
            buf.clear()
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        return {"is_success": bool(success), "t_ns": self.time_ns, "task": self.task,
                "split": self.split, "instruction": self.instruction}

    # ------------------------------------------------------------------ metadata

    def suite_metadata(self) -> dict[str, Any]:
        """JSON-able description of the suite for dataset and checkpoint metadata."""
        return {
            "suite": self.suite_name,
            "version": self.suite_version,
            "env_id": self.spec.id if self.spec is not None else self.default_env_id,
            "task_config": self.task_config(),
            "streams": [s.to_dict() for s in self.stream_specs.values()],
            "default_stages": [s.to_dict() for s in self.default_stages()],
            "control_hz": self.control_hz,
            "physics_hz": self.physics_hz,
            "episode_s": self.episode_s,
        }


SUITE_PRESETS = ("small", "full")
"""Names of the suites' presets (camera sizes, drawing detail): ``small`` (96 / 64 px cameras,
low-poly drawing: what 2 cores render fast) and ``full`` (224 px cameras and detailed meshes,
the paper's images). Distinct from the training presets ``cpu`` / ``paper``
(``mrest.configs.preset``), which size the networks."""

SUITE_PRESET_ALIASES = {"cpu": "small", "paper": "full"}
"""Earlier names of the suite presets (datasets recorded before the rename carry them)."""


def suite_preset(name: str) -> str:
    """The suite preset ``name`` means (its earlier names accepted); ValueError if unknown."""
    name = SUITE_PRESET_ALIASES.get(name, name)
    if name not in SUITE_PRESETS:
        raise ValueError(f"unknown suite preset {name!r}; choose from {', '.join(SUITE_PRESETS)}")
    return name


def action_stream_spec(dim: int, control_hz: float) -> StreamSpec:
    """The ``action`` stream (recorded at the control rate, ``t_ns = tau_k``)."""
    return StreamSpec("action", StreamKind.ACTION, (dim,), "float32", control_hz)
