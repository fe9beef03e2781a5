"""The robot interface the runtime drives: streams with capture times in, an end-effector
target out, hold, stop.

A robot publishes every sensor sample to a sink, ``sink(stream, capture_t_ns, sample)``, from its
own thread(s), with capture times on the runtime's clock. The runtime sends it actions in the
policy's units (delta end-effector position + gripper); the robot turns them into a clipped
end-effector target with :meth:`Robot.action_to_target` (workspace and speed limits applied in
one place) and tracks it with its own low-level controller.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrest.runtime.clock import Clock
from mrest.streams import StreamSpec

SampleSink = Callable[[str, int, np.ndarray], object]
"""``sink(stream, capture_t_ns, sample)``; the return value is ignored."""


@dataclass(frozen=True)
class ActionLimits:
    """Workspace box and speed limit applied to every end-effector target."""

    workspace_low: tuple[float, float, float]
    """Lower corner of the reachable box (m, robot base frame)."""
    workspace_high: tuple[float, float, float]
    """Upper corner of the box (m)."""
    max_speed_m_s: float
    """Largest target speed; a delta bigger than ``max_speed * dt`` is shortened."""

    def clip_target(self, previous: np.ndarray, desired: np.ndarray, dt_s: float) -> np.ndarray:
        """(3,) desired target -> (3,) target inside the box, at most ``max_speed * dt`` away.

        A desired target with a NaN or infinite coordinate is no target: the previous one is
        kept (the robot holds), never a NaN (``np.clip`` passes NaN through, and an infinite
        step scaled to the speed limit is ``inf * 0 = NaN``)."""
        previous = np.asarray(previous, np.float64)
        desired = np.asarray(desired, np.float64)
        if not (np.isfinite(desired).all() and np.isfinite(previous).all()):
            return np.clip(np.nan_to_num(previous), self.workspace_low, self.workspace_high)
        step = desired - previous
        norm = float(np.linalg.norm(step))
        limit = self.max_speed_m_s * max(dt_s, 0.0)
        if norm > limit:
            step *= limit / norm
        return np.clip(previous + step, self.workspace_low, self.workspace_high)


def finite_action(action: np.ndarray) -> np.ndarray | None:
    """The action as a flat float64 array, or None if any element is NaN or infinite (a robot
    then holds instead of moving; the executor rejects such actions before they get here)."""
    a = np.asarray(action, np.float64).reshape(-1)
    return a if np.isfinite(a).all() else None


@dataclass(frozen=True)
class Command:
    """One end-effector command as sent to the low-level controller."""

    t_ns: int
    """Clock time it was sent."""
    target: np.ndarray
    """(3,) end-effector position target (m), already clipped."""
    gripper: float
    """Gripper command in the policy's units."""


class Robot(abc.ABC):
    """A robot the runtime can drive."""

    stream_specs: dict[str, StreamSpec]
    """Streams it publishes, with nominal rates."""

    def prepare(self) -> None:
        """Slow setup (build a simulation, connect) before the run's clock starts; optional."""
        return None

    @abc.abstractmethod
    def start(self, clock: Clock, sink: SampleSink) -> None:
        """Start publishing samples (capture times on ``clock``) from the robot's own thread."""

    @abc.abstractmethod
    def apply_action(self, action: np.ndarray, t_ns: int) -> Command:
        """Turn a policy action into a clipped target and send it; returns what was sent.
        Ignored (returns the hold command) once :meth:`hold` was called."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Hold the current position from now on, whatever actions arrive."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop publishing and release the robot (idempotent)."""

    @property
    @abc.abstractmethod
    def held(self) -> bool:
        """True once :meth:`hold` was called."""

    def errors(self) -> list[str]:
        """Faults the robot's own thread hit (e.g. the simulation raised)."""
        return []

    def describe(self) -> dict[str, Any]:
        """JSON-able settings and counters of the robot link that shape timing (recorded with
        the run's metrics); empty by default."""
        return {}
