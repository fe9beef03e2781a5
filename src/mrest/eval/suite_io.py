"""The suites as evaluation sees them: task lists per split, environments, stream checks.

Thin over the suite registry :mod:`mrest.envs.suites`; the only place evaluation touches it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mrest.cli import UserError
from mrest.streams import StageSpec, StreamSpec

SPLITS = ("train", "heldout-visual", "heldout-geometry")
"""Every suite's splits: train, unseen colours/textures, unseen shapes/sizes."""


def _registry() -> Any:
    import mrest.envs  # noqa: F401  (sets MUJOCO_GL, registers the Gymnasium ids)
    from mrest.envs import suites

    return suites


def suite_names() -> list[str]:
    return sorted(_registry().SUITES)


def check_split(split: str) -> None:
    if split not in SPLITS:
        raise UserError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")


def suite_tasks(suite: str, split: str) -> list[str]:
    """Task names of ``suite`` evaluated on ``split`` (raises UserError for unknown ones)."""
    check_split(split)
    reg = _registry()
    if suite not in reg.SUITES:
        raise UserError(f"unknown suite {suite!r}; known suites: {', '.join(suite_names())}")
    return list(reg.SUITES[suite].tasks)


def make_env(suite: str, task: str, split: str, env_kwargs: Mapping[str, Any] | None = None
             ) -> Any:
    """A Gymnasium environment of one task of a suite on one split."""
    import gymnasium

    reg = _registry()
    info = reg.SUITES[suite]
    return gymnasium.make(info.env_id, task=task, split=split, **dict(env_kwargs or {}))


def check_streams(policy_streams: Mapping[str, StreamSpec], stages: tuple[StageSpec, ...],
                  env_streams: Mapping[str, StreamSpec], where: str) -> None:
    """Every stream a stage reads must exist in the suite with the same shape and dtype."""
    problems = []
    for name in sorted({s for st in stages for s in st.streams}):
        want = policy_streams.get(name)
        have = env_streams.get(name)
        if have is None:
            problems.append(f"stream {name!r} is not provided by the suite (it provides "
                            f"{', '.join(sorted(env_streams))})")
        elif want is not None and (want.shape != have.shape or want.dtype != have.dtype):
            problems.append(f"stream {name!r}: policy was trained on shape {list(want.shape)} "
                            f"{want.dtype}, suite provides {list(have.shape)} {have.dtype}")
    if problems:
        raise UserError(f"{where} does not match the suite: " + "; ".join(problems))
