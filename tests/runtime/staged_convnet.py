"""A small but real staged policy for runtime tests: one conv net or MLP per stage.

It implements ``mrest.policy_api.StagedPolicy`` over the MT-Coarse stream layout, so the runtime
can be tested before (and independently of) the MResT policy.
"""

from __future__ import annotations

import torch
from torch import nn

from mrest.policy_api import StageInputs
from mrest.streams import StageSpec, StreamKind, StreamSpec


def coarse_like_streams(image: int = 32) -> dict[str, StreamSpec]:
    """The MT-Coarse stream layout at a small image size."""
    return {
        "third_person_rgb": StreamSpec("third_person_rgb", StreamKind.RGB, (image, image, 3),
                                       "uint8", 30.0),
        "wrist_rgb": StreamSpec("wrist_rgb", StreamKind.RGB, (image, image, 3), "uint8", 30.0),
        "force_torque": StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32",
                                   250.0),
        "proprio": StreamSpec("proprio", StreamKind.PROPRIO, (4,), "float32", 250.0),
    }


def default_stages(slow_hz: float = 5.0, mid_hz: float = 20.0, fast_hz: float = 75.0,
                   ft_window: int = 1) -> tuple[StageSpec, ...]:
    return (
        StageSpec("slow", slow_hz, ("third_person_rgb",)),
        StageSpec("mid", mid_hz, ("wrist_rgb",), ("slow",)),
        StageSpec("fast", fast_hz, ("force_torque", "proprio"), ("mid",),
                  history={"force_torque": ft_window} if ft_window > 1 else {}),
    )


def _conv(width: int) -> nn.Module:
    return nn.Sequential(
        nn.Conv2d(3, width, 5, stride=2), nn.ReLU(),
        nn.Conv2d(width, width, 3, stride=2), nn.ReLU(),
        nn.AdaptiveAvgPool2d(1), nn.Flatten(),
    )


def _image(x: torch.Tensor) -> torch.Tensor:
    """(B, window, H, W, 3) uint8 -> (B, 3, H, W) float of the newest sample."""
    return x[:, -1].permute(0, 3, 1, 2).float() / 255.0


class StagedConvNet(nn.Module):
    """slow: conv on the third-person image; mid: conv on the wrist image + slow features;
    fast: MLP on force-torque, proprio and mid features -> (B, action_dim) action."""

    def __init__(self, streams: dict[str, StreamSpec] | None = None,
                 stages: tuple[StageSpec, ...] | None = None, width: int = 16,
                 action_dim: int = 4):
        super().__init__()
        self.streams = streams or coarse_like_streams()
        self.stages = stages or default_stages()
        self.width = width
        self.ft_window = self.stages[-1].window("force_torque")
        self.slow_net = _conv(width)
        self.mid_net = _conv(width)
        self.mid_fuse = nn.Linear(2 * width, width)
        proprio = self.streams["proprio"].shape[0]
        self.fast_net = nn.Sequential(nn.Linear(6 * self.ft_window + proprio + width, 64),
                                      nn.ReLU(), nn.Linear(64, action_dim))

    def reset(self) -> None:
        pass

    def _upstream(self, inputs: StageInputs, name: str, batch: int) -> torch.Tensor:
        if bool(inputs.upstream_missing[name].all()):
            return torch.zeros(batch, self.width)
        return inputs.upstream[name]

    def stage_forward(self, stage: str, inputs: StageInputs) -> torch.Tensor:
        if stage == "slow":
            return self.slow_net(_image(inputs.streams["third_person_rgb"]))  # (B, width)
        if stage == "mid":
            wrist = self.mid_net(_image(inputs.streams["wrist_rgb"]))  # (B, width)
            slow = self._upstream(inputs, "slow", wrist.shape[0])
            return torch.relu(self.mid_fuse(torch.cat([wrist, slow], dim=-1)))
        if stage == "fast":
            ft = inputs.streams["force_torque"].flatten(1)  # (B, window * 6)
            pr = inputs.streams["proprio"][:, -1]  # (B, proprio)
            mid = self._upstream(inputs, "mid", ft.shape[0])
            return torch.tanh(self.fast_net(torch.cat([ft, pr, mid], dim=-1)))  # (B, action)
        raise KeyError(stage)
