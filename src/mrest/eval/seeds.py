"""Episode seeds: a pure function of (eval seed, task, episode index).

Derived with SHA-256 rather than Python's ``hash`` (salted per process) or a shared RNG (order
dependent), so any worker can compute any episode's seed and serial and parallel runs agree.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass


def episode_seed(seed: int, task: str, index: int) -> int:
    """Seed of episode ``index`` of ``task`` in an evaluation seeded with ``seed`` (0..2**31-1)."""
    digest = hashlib.sha256(f"mrest-eval/{int(seed)}/{task}/{int(index)}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFF_FFFF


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


def plan_episodes(tasks: list[str], episodes_per_task: int, seed: int) -> list[EpisodeJob]:
    """Every episode of an evaluation, task-major, with derived seeds."""
    jobs = []
    for task in tasks:
        for i in range(episodes_per_task):
            jobs.append(EpisodeJob(len(jobs), task, i, episode_seed(seed, task, i)))
    return jobs
