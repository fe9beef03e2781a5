"""Rollout workers: each loads the policy itself, keeps one environment per task, one torch
thread, and runs :class:`~mrest.eval.seeds.EpisodeJob`s.

The serial path runs the very same functions in-process, so one worker and K spawned workers
compute every episode identically (same seed, same thread count, same code).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.eval.policy_source import PolicySource, load_policy
from mrest.eval.rollout import EpisodeResult, run_episode
from mrest.eval.seeds import EpisodeJob


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs besides the policy source (picklable)."""

    suite: str
    """Suite name."""
    split: str
    """Split the environments are built on."""
    latency_s: dict[str, float] | None
    """Per-stage latency in seconds (None = the policy's stage specs)."""
    video_orders: frozenset[int] = frozenset()
    """Positions in the episode list to record a video of."""
    video_dir: str | None = None
    """Where videos go (None = no videos)."""
    timeline_orders: frozenset[int] = frozenset({0})
    """Positions in the episode list whose stage timeline is returned (for reports)."""
    max_steps: int | None = None
    """Cap on control steps per episode (None = the environment's own limit)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for every environment."""
    suite_info: Any = None
    """The registry's ``SuiteInfo``, re-registered in workers where it is missing (suites
    registered at run time, outside ``mrest.envs.suites``)."""
    chunk_decay: float | None = None
    """Blend the policy's action chunks with this decay (None = its config's)."""


class _State:
    policy: Any = None
    spec: WorkerSpec | None = None
    envs: dict[str, Any] = {}


def init_worker(source: PolicySource, spec: WorkerSpec, policy: Any = None) -> None:
    """Process initializer: one torch thread, then build the policy (or adopt a live one)."""
    import torch

    torch.set_num_threads(1)
    if spec.suite_info is not None:
        from mrest.envs.suites import SUITES, register_suite

        if spec.suite not in SUITES:
            register_suite(spec.suite_info)
    _State.policy = policy if policy is not None else load_policy(source)
    if spec.chunk_decay is not None:
        from mrest.chunks import set_chunk_decay

        set_chunk_decay(_State.policy, spec.chunk_decay)
    _State.spec = spec
    _State.envs = {}


def close_worker() -> None:
    for env in _State.envs.values():
        env.close()
    _State.envs = {}
    _State.policy = None


def run_job(job: EpisodeJob) -> tuple[EpisodeResult, dict[str, Any] | None]:
    """Run one episode in this worker; write its video and return its timeline if asked."""
    from mrest.eval.suite_io import make_env

    spec = _State.spec
    assert spec is not None, "init_worker was not called"
    env = _State.envs.get(job.task)
    if env is None:
        env = _State.envs[job.task] = make_env(spec.suite, job.task, spec.split, spec.env_kwargs)
    wants_video = spec.video_dir is not None and job.order in spec.video_orders
    wants_timeline = job.order in spec.timeline_orders
    result, trace = run_episode(env, _State.policy, job.task, job.index, job.seed,
                                spec.latency_s, spec.max_steps,
                                record_trace=wants_video or wants_timeline,
                                trace_streams=_camera_streams(env) if wants_video else ())
    if trace is None:
        return result, None
    if wants_video:
        from mrest.eval.video import write_episode_video

        write_episode_video(trace, video_path(Path(spec.video_dir), job), title=result.instruction)
    timeline = None
    if wants_timeline:
        from mrest.eval.timeline import Timeline

        label = f"{job.task} episode {job.index} (seed {job.seed})"
        timeline = Timeline.from_records(trace.records, trace.stages, trace.end_ns,
                                         label).to_dict()
    return result, timeline


def video_path(video_dir: Path, job: EpisodeJob) -> Path:
    return video_dir / f"episode{job.order:04d}_{job.task}_{job.index}.mp4"


def _camera_streams(env: Any) -> tuple[str, ...]:
    from mrest.streams import StreamKind

    specs = env.unwrapped.stream_specs
    return tuple(n for n, s in specs.items() if s.kind == StreamKind.RGB)


@contextmanager
def torch_threads(n: int):
    """Temporarily set torch's intra-op thread count (restored afterwards)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
