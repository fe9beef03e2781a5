"""MT-Coarse's configuration: :class:`CoarseConfig` and its named presets (``cpu``, ``paper``).

Apart from the env (:mod:`mrest.envs.suites.coarse`) so that the simulation
(:mod:`mrest.envs.suites.coarse_sim`) and the env both read it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from mrest.envs.base import suite_preset
from mrest.envs.objects import SPLITS
from mrest.envs.robot.osc import OSCConfig
from mrest.envs.suites.coarse_tasks import TASKS


@dataclass(frozen=True)
class CoarseConfig:
    """Everything that configures MT-Coarse (rates, resolutions, limits, task mix)."""

    preset: str = "small"
    """Name of the suite preset this config came from (informational;
    ``mrest.envs.base.SUITE_PRESETS``)."""
    third_person_size: tuple[int, int] = (96, 96)
    """(H, W) of the third-person camera."""
    wrist_size: tuple[int, int] = (64, 64)
    """(H, W) of the wrist camera."""
    camera_hz: float = 30.0
    """Rate of both cameras."""
    force_torque_hz: float = 250.0
    """Rate of the wrist force-torque sensor."""
    proprio_hz: float = 250.0
    """Rate of proprioception."""
    control_hz: float = 75.0
    """Rate of ``step()`` (one action per tick)."""
    physics_hz: float = 750.0
    """Physics and low-level controller rate (1.33 ms step; every default rate divides it)."""
    episode_s: float = 8.0
    """Time limit of an episode (sim seconds)."""
    tasks: tuple[str, ...] = TASKS
    """Tasks an episode is drawn from."""
    split: str = "train"
    """Object split: ``train``, ``heldout-visual`` or ``heldout-geometry``."""
    n_distractors: tuple[int, int] = (3, 5)
    """Inclusive range of the number of distractor objects."""
    max_delta: float = 0.01
    """Largest per-axis TCP target move per control tick (m): 0.75 m/s at 75 Hz."""
    max_lead: float = 0.04
    """Largest distance (m) the commanded target may lead the measured TCP, per axis."""
    workspace_low: tuple[float, float, float] = (0.25, -0.32, 0.005)
    """Lower corner of the TCP workspace box (m, robot base frame)."""
    workspace_high: tuple[float, float, float] = (0.70, 0.32, 0.32)
    """Upper corner of the TCP workspace box."""
    osc: OSCConfig = field(default_factory=OSCConfig)
    """Gains of the operational-space controller."""
    wrist_fovy: float = 70.0
    """Vertical field of view of the wrist camera (degrees)."""
    robot_visual: str = "lowpoly"
    """How the arm is drawn: ``lowpoly`` (hulls of 24 points per link, ~44 faces: fastest),
    ``hull`` (the links' collision hulls, 200-300 faces) or ``mesh`` (the detailed meshes, slow
    on software GL). Physics always uses the collision hulls."""
    low_poly: bool = True
    """Coarse tessellation of primitives (4x cheaper frames on software GL; see render.py)."""
    render_size: int = 224
    """Size of ``render()`` frames (third-person camera)."""
    terminate_on_success: bool = True
    """End the episode on the first tick the success test holds."""
    blank_cameras: bool = False
    """Return black camera frames without rendering (expert evaluation; physics unchanged)."""

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; choose from {SPLITS}")


PRESETS: dict[str, CoarseConfig] = {
    "small": CoarseConfig(),
    "full": CoarseConfig(preset="full", third_person_size=(224, 224), wrist_size=(224, 224),
                         robot_visual="mesh", low_poly=False),
}
"""MT-Coarse's suite presets (``mrest.envs.base.SUITE_PRESETS``; ``cpu`` / ``paper`` are
their earlier names)."""


def make_config(preset: str = "small", **overrides: Any) -> CoarseConfig:
    return replace(PRESETS[suite_preset(preset)], **overrides)
