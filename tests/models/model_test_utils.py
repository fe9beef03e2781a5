"""Helpers for model tests (imported by name; basenames are unique across tests/)."""

from __future__ import annotations

from mrest.configs import AugmentConfig
from mrest.models.tiny import tiny_policy_config as tiny_policy_cfg  # noqa: F401
from mrest.streams import StageSpec, StreamKind, StreamSpec


def tiny_streams(hw=(24, 24), first_person: str = "wrist_rgb") -> dict[str, StreamSpec]:
    specs = [
        StreamSpec("third_person_rgb", StreamKind.RGB, (*hw, 3), "uint8", 30.0),
        StreamSpec(first_person, StreamKind.RGB, (*hw, 3), "uint8", 30.0),
        StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0),
        StreamSpec("proprio", StreamKind.PROPRIO, (4,), "float32", 250.0),
        StreamSpec("action", StreamKind.ACTION, (4,), "float32", 75.0),
    ]
    return {s.name: s for s in specs}


def tiny_stages(first_person: str = "wrist_rgb", latency=(0.0, 0.0, 0.0)):
    return (
        StageSpec("slow", 5.0, ("third_person_rgb",), latency_s=latency[0]),
        StageSpec("mid", 20.0, (first_person,), ("slow",), latency_s=latency[1]),
        StageSpec("fast", 75.0, ("force_torque", "proprio"), ("mid",), latency_s=latency[2]),
    )


def tiny_augment() -> AugmentConfig:
    return AugmentConfig()
