"""The interface every policy offers to training, simulated evaluation and the runtime.

A policy is a chain of stages (``mrest.streams.StageSpec``). Callers never look inside a stage's
output: they read inputs by the schedule rule, call :meth:`StagedPolicy.stage_forward`, cache
what it returns with its tick time, and hand it to the downstream stages. The last stage returns
the action. Training calls :meth:`StagedPolicy.forward` (LeRobot habit: ``-> (loss, info)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import torch

from mrest.streams import StageSpec, StreamSpec


@dataclass
class StageInputs:
    """Everything one stage reads at one tick, batched.

    Images are raw ``uint8`` HWC as recorded; vectors are ``float32`` as recorded. The policy
    normalises, augments (in training) and embeds them itself.
    """

    streams: dict[str, torch.Tensor] = field(default_factory=dict)
    """stream -> (B, window, *sample_shape) samples picked by the schedule rule, oldest first."""
    stream_missing: dict[str, torch.Tensor] = field(default_factory=dict)
    """stream -> (B, window) bool, True where the sample did not exist yet (data is zeros)."""
    upstream: dict[str, Any] = field(default_factory=dict)
    """upstream stage -> its cached output, exactly as its ``stage_forward`` returned it."""
    upstream_missing: dict[str, torch.Tensor] = field(default_factory=dict)
    """upstream stage -> (B,) bool, True where no output was available yet."""
    instruction: list[str] = field(default_factory=list)
    """(B,) language instruction of each episode."""


@runtime_checkable
class StagedPolicy(Protocol):
    """What evaluation and the runtime rely on."""

    stages: tuple[StageSpec, ...]
    """Stage specs in execution order (upstream first); the last one outputs the action."""
    streams: dict[str, StreamSpec]
    """Specs of the streams the policy was trained on (checked against a suite at load)."""

    def stage_forward(self, stage: str, inputs: StageInputs) -> Any:
        """Run one stage. The last stage returns the action as a (B, action_dim) tensor in the
        environment's units (normaliser applied inside the policy)."""
        ...

    def reset(self) -> None:
        """Forget any per-episode state."""
        ...
