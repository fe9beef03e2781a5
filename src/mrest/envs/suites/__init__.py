"""The suite registry: one :class:`SuiteInfo` per task suite, found automatically.

Every module in this package that defines a module-level ``SUITE = SuiteInfo(...)`` is a suite
(so adding a suite is adding one file; e.g. ``suites/dynamic.py``). Entry points are
``"module:attribute"`` strings so nothing heavy is imported until an env is made.

    from mrest.envs.suites import SUITES, make_env, make_expert
    env = make_env("coarse", split="heldout-visual")
    expert = make_expert("coarse", env)
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class SuiteInfo:
    """How to build a suite's envs and experts, and what its Gymnasium ids are."""

    name: str
    """Short name used on the command line, e.g. ``"coarse"``."""
    env_entry: str
    """``"module:Class"`` of the env; its constructor takes the ``env_ids`` kwargs."""
    expert_entry: str
    """``"module:function"`` taking the env and returning an :class:`mrest.envs.base.Expert`."""
    stages_entry: str
    """``"module:function"`` returning the suite's default ``tuple[StageSpec, ...]``."""
    env_ids: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Gymnasium id -> constructor kwargs, e.g. ``{"mrest/Coarse-v0": {}}``."""
    tasks: tuple[str, ...] = ()
    """Task names; the env constructor accepts ``task=<one of them>`` and ``split=``."""
    splits: tuple[str, ...] = ("train",)
    """Splits the suite defines."""
    max_episode_steps: int | None = None
    """Time limit in control ticks, for ``gymnasium.register`` (the env also truncates)."""
    description: str = ""

    @property
    def env_id(self) -> str:
        """The suite's main Gymnasium id (the first of :attr:`env_ids`)."""
        return next(iter(self.env_ids))


def _load(entry: str) -> Any:
    module, _, attr = entry.partition(":")
    return getattr(importlib.import_module(module), attr)


def _discover() -> dict[str, SuiteInfo]:
    found: dict[str, SuiteInfo] = {}
    for mod in pkgutil.iter_modules(__path__):
        if mod.name.startswith("_"):
            continue
        info = getattr(importlib.import_module(f"{__name__}.{mod.name}"), "SUITE", None)
        if isinstance(info, SuiteInfo):
            found[info.name] = info
    return found


SUITES: dict[str, SuiteInfo] = _discover()


def register_suite(info: SuiteInfo) -> None:
    """Add a suite defined outside this package (and register its Gymnasium ids)."""
    SUITES[info.name] = info
    register_gym_ids(info)


def get_suite(name: str) -> SuiteInfo:
    if name not in SUITES:
        raise KeyError(f"unknown suite {name!r}; choose from {sorted(SUITES)}")
    return SUITES[name]


def suite_version(suite: str) -> str:
    """The version the suite's env records in its datasets (``suite_version``), without
    building an env."""
    return str(_load(get_suite(suite).env_entry).suite_version)


def make_env(suite: str, **kwargs: Any):
    """Construct suite ``suite``'s env directly (no Gymnasium wrappers)."""
    return _load(get_suite(suite).env_entry)(**kwargs)


def config_from_record(suite: str, task_config: dict[str, Any]) -> Any:
    """The suite env's config object exactly as a dataset or checkpoint recorded it (its suite
    record's ``task_config``), for the env class's ``config_type``."""
    from mrest.configs import dataclass_from_dict

    cls = _load(get_suite(suite).env_entry)
    config_type = getattr(cls, "config_type", None)
    if config_type is None:
        raise TypeError(f"suite {suite!r}: its env declares no config_type to rebuild a "
                        "recorded configuration from")
    return dataclass_from_dict(config_type, dict(task_config))


def make_env_from_record(suite: str, task_config: dict[str, Any] | None, **kwargs: Any):
    """The one way to rebuild a suite's env as a recording configured it (collection appending
    to a dataset, evaluation, the simulated robot): every recorded setting (camera sizes,
    rates, appearance, limits) from ``task_config``, with ``kwargs`` (``split``, ``task``, ...)
    on top. Without a record the suite's defaults are used."""
    if task_config:
        config = config_from_record(suite, task_config)
        # config fields among the kwargs (e.g. blank_cameras) go onto the recorded config; the
        # split and the task(s) stay constructor arguments, which every suite env applies
        # (MT-Dynamic's config has a field ``task``, its task parameters: not the task name)
        onto = {f.name for f in dataclasses.fields(config)} - {"split", "task", "tasks"}
        config = dataclasses.replace(config, **{k: v for k, v in kwargs.items() if k in onto})
        kwargs = {"config": config, **{k: v for k, v in kwargs.items() if k not in onto}}
    return make_env(suite, **kwargs)


def make_expert(suite: str, env: Any):
    factory: Callable[[Any], Any] = _load(get_suite(suite).expert_entry)
    return factory(env)


def default_stages(suite: str):
    return _load(get_suite(suite).stages_entry)()


def register_gym_ids(info: SuiteInfo) -> None:
    import gymnasium as gym

    for env_id, kwargs in info.env_ids.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=info.env_entry, kwargs=dict(kwargs),
                         max_episode_steps=info.max_episode_steps, disable_env_checker=True)


for _info in SUITES.values():
    register_gym_ids(_info)
