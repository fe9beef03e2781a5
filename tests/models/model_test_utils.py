"""Helpers for model tests (imported by name; basenames are unique across tests/)."""

from __future__ import annotations

import torch

from mrest.configs import AugmentConfig
from mrest.models.policy import TrainBatch
from mrest.models.tiny import tiny_policy_config as tiny_policy_cfg  # noqa: F401
from mrest.policy_api import StageInputs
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


def random_train_batch(instruction: str, bs: int = 2, bm: int = 3, bf: int = 6) -> TrainBatch:
    """A rate-aware batch over ``tiny_streams()``: 2 slow rows, 3 mid rows, 6 control ticks."""
    g = torch.Generator().manual_seed(1)

    def img(n: int) -> torch.Tensor:  # (n, window 1, H, W, 3) uint8
        return torch.randint(0, 256, (n, 1, 24, 24, 3), generator=g, dtype=torch.uint8)

    slow = StageInputs(streams={"third_person_rgb": img(bs)}, instruction=[instruction] * bs)
    mid = StageInputs(streams={"wrist_rgb": img(bm)}, instruction=[instruction] * bm,
                      upstream_missing={"slow": torch.tensor([False, True, False])})
    fast = StageInputs(streams={"force_torque": torch.randn(bf, 1, 6, generator=g),
                                "proprio": torch.randn(bf, 1, 4, generator=g)},
                       instruction=[instruction] * bf,
                       upstream_missing={"mid": torch.zeros(bf, dtype=torch.bool)})
    action = torch.randn(bf, 4, generator=g)
    action[:, 3] = (action[:, 3] > 0).float() * 2 - 1
    return TrainBatch(inputs={"slow": slow, "mid": mid, "fast": fast},
                      rows={"mid": torch.tensor([0, 0, 1]),
                            "fast": torch.tensor([0, 0, 1, 1, 2, 2])}, action=action)
