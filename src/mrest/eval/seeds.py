"""Episode seeds: a pure function of (seed set, eval seed, task, episode index).

Derived with SHA-256 rather than Python's ``hash`` (salted per process) or a shared RNG (order
dependent), so any worker can compute any episode's seed and serial and parallel runs agree.

Two named seed sets keep choosing apart from reporting (``../shared/DESIGN.md``, "Measuring
success"): ``validation`` seeds are for deciding between variants, ``test`` seeds for the
figures that are reported. They are disjoint by construction (validation seeds are even, test
seeds odd), and both lie at or above 2**32, where no collection seed lies
(:func:`mrest.envs.expert_eval.episode_seed` gives 32-bit seeds), so no evaluation episode
is a training scene.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

SEED_SETS = ("validation", "test")
"""Named ranges of evaluation episode seeds: ``validation`` (choose) and ``test`` (report)."""

_EVAL_SEED_BASE = 1 << 32


def check_seed_set(seed_set: str) -> str:
    if seed_set not in SEED_SETS:
        raise ValueError(f"unknown seed set {seed_set!r}; choose from {list(SEED_SETS)}")
    return seed_set


def episode_seed(seed: int, task: str, index: int, seed_set: str = "validation") -> int:
    """Seed of episode ``index`` of ``task`` in an evaluation seeded ``seed`` on ``seed_set``
    (in [2**32, 2**33); even for ``validation``, odd for ``test``)."""
    check_seed_set(seed_set)
    digest = hashlib.sha256(f"mrest-eval/{int(seed)}/{task}/{int(index)}".encode()).digest()
    h = int.from_bytes(digest[:4], "little")
    parity = SEED_SETS.index(seed_set)
    return _EVAL_SEED_BASE + ((h & ~1) | parity)


def seed_set_of(seed: int) -> str | None:
    """Which seed set an episode seed belongs to (None: not an evaluation seed)."""
    if not _EVAL_SEED_BASE <= int(seed) < 2 * _EVAL_SEED_BASE:
        return None
    return SEED_SETS[int(seed) & 1]


@dataclass(frozen=True)
class EpisodeJob:
    """One rollout to run: its place in the results and its seed."""

    order: int
    """Position in the evaluation's episode list (task-major, then episode index)."""
    task: str
    """Task name within the suite."""
    index: int
    """Episode index within the task (0..episodes_per_task-1)."""
    seed: int
    """Environment reset seed, from :func:`episode_seed`."""


def plan_episodes(tasks: list[str], episodes_per_task: int, seed: int,
                  seed_set: str = "validation") -> list[EpisodeJob]:
    """Every episode of an evaluation, task-major, with derived seeds."""
    jobs = []
    for task in tasks:
        for i in range(episodes_per_task):
            jobs.append(EpisodeJob(len(jobs), task, i, episode_seed(seed, task, i, seed_set)))
    return jobs
