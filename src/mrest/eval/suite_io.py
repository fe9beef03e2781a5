"""The suites as evaluation sees them: task lists per split, environments, stream checks.

Thin over the suite registry :mod:`mrest.envs.suites`; the only place evaluation touches it.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from typing import Any

from mrest.eval.errors import SuiteError
from mrest.streams import StageSpec, StreamSpec

SPLITS = ("train", "heldout-visual", "heldout-geometry")
"""Every suite's splits: train, unseen colours/textures, unseen shapes/sizes."""


def _registry() -> Any:
    import mrest.envs  # noqa: F401  (sets MUJOCO_GL before MuJoCo loads)
    from mrest.envs import suites

    return suites


def suite_info(suite: str) -> Any:
    """The registry's ``SuiteInfo`` of ``suite`` (SuiteError naming the known ones if unknown)."""
    reg = _registry()
    if suite not in reg.SUITES:
        raise SuiteError(f"unknown suite {suite!r}; known suites: "
                         f"{', '.join(sorted(reg.SUITES)) or '(none registered)'}")
    return reg.SUITES[suite]


def _env_class(info: Any) -> Any:
    module, _, attr = info.env_entry.partition(":")
    return getattr(importlib.import_module(module), attr)


def check_split(suite: str, split: str) -> None:
    splits = tuple(getattr(suite_info(suite), "splits", SPLITS))
    if split not in splits:
        raise SuiteError(f"unknown split {split!r} for suite {suite!r}; choose one of "
                         f"{', '.join(splits)}")


def suite_tasks(suite: str, split: str) -> list[str]:
    """Task names of ``suite`` evaluated on ``split`` (raises SuiteError for unknown ones).

    From ``SuiteInfo.tasks`` when the registry records it, else the ``TASKS`` of the env's
    module.
    """
    info = suite_info(suite)
    check_split(suite, split)
    tasks = getattr(info, "tasks", None)
    if not tasks:
        tasks = importlib.import_module(_env_class(info).__module__).TASKS
    return list(tasks)


def make_env(suite: str, task: str, split: str, env_kwargs: Mapping[str, Any] | None = None
             ) -> Any:
    """An environment of one task of a suite on one split (constructed without wrappers).

    Suites take the task as ``task=task`` (the registry's contract) or, in older constructors,
    as ``tasks=(task,)`` (episodes drawn from a task list); the signature decides.
    """
    info = suite_info(suite)
    params = inspect.signature(_env_class(info)).parameters
    kwargs: dict[str, Any] = {"split": split, **dict(env_kwargs or {})}
    if "task" in params or "tasks" not in params:
        kwargs["task"] = task
    else:
        kwargs["tasks"] = (task,)
    record = kwargs.pop(RECORD_KEY, None)
    return _registry().make_env_from_record(suite, record, **kwargs)


RECORD_KEY = "task_config"
"""The ``env_kwargs`` entry that carries a recorded suite config (:func:`recorded_env`)."""


def recorded_env(suite: str, task_config: Mapping[str, Any] | None) -> dict[str, Any]:
    """Env kwargs that rebuild the suite exactly as the training data recorded it (camera
    sizes, rates, appearance, limits: ``mrest.envs.suites.make_env_from_record``); the split
    and task stay evaluation's to choose. {} when nothing was recorded."""
    suite_info(suite)  # an unknown suite is a SuiteError here
    return {RECORD_KEY: dict(task_config)} if task_config else {}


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
        raise SuiteError(f"{where} does not match the suite: " + "; ".join(problems))
