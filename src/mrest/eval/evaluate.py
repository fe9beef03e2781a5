"""Evaluate a policy on a suite split: success per task and mean, as ``eval.json`` + ``eval.md``.

    result = evaluate("runs/a/checkpoint", suite="coarse", split="train",
                      episodes_per_task=20, workers=2, seed=0, out_dir="runs/a/eval")
    result.success_mean, result.per_task, result.json_path

Episode seeds depend only on (seed, task, episode index), each worker loads the policy itself
and runs with one torch thread, so any number of workers gives the same numbers as one, and so
does ``backend="ray"`` (every episode a Ray task, results in episode order;
:mod:`mrest.distributed.ray_backend`).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.checkpoints.identity import PolicyIdentity, canonical_hash
from mrest.distributed.backend import check_backend
from mrest.errors import ConfigError
from mrest.eval.errors import ResultsError, SuiteError
from mrest.eval.latency import LatencySetting, check_stages
from mrest.eval.policy_source import PolicySource, identify, is_checkpoint_path, load_policy
from mrest.eval.rollout import EpisodeResult
from mrest.eval.seeds import SEED_SETS, EpisodeJob, plan_episodes
from mrest.eval.stats import wilson_interval
from mrest.eval.suite_io import (
    check_streams,
    make_env,
    recorded_env,
    suite_info,
    suite_tasks,
)
from mrest.eval.workers import WorkerSpec, close_worker, init_worker, run_job, torch_threads
from mrest.policy_api import StagedPolicy

SCHEMA = "mrest.eval/1"


@dataclass
class EvalResult:
    """Results of one evaluation (the content of ``eval.json``)."""

    suite: str
    split: str
    seed: int
    episodes_per_task: int
    episodes: list[EpisodeResult]
    checkpoint: PolicyIdentity
    latency: LatencySetting
    config: dict[str, Any] = field(default_factory=dict)
    """The evaluation settings that decide the numbers (hashed into ``config_sha256``)."""
    wall_s: float = 0.0
    workers: int = 1
    json_path: Path | None = None
    md_path: Path | None = None
    videos: list[Path] = field(default_factory=list)
    tags: dict[str, Any] = field(default_factory=dict)
    """Free-form labels (e.g. ``protocol_epoch``), not part of the config identity."""
    timelines: list[dict[str, Any]] = field(default_factory=list)
    """Stage timelines (``Timeline.to_dict``) of the first episode, written to timeline.json."""
    seed_set: str = "validation"
    """Which named range of episode seeds was used (``mrest.eval.seeds.SEED_SETS``)."""
    backend: str = "local"
    """What ran the episodes (``local`` or ``ray``); timing only, the numbers do not depend on
    it."""

    @property
    def per_task(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for ep in self.episodes:
            t = out.setdefault(ep.task, {"successes": 0, "episodes": 0,
                                         "instruction_example": ep.instruction})
            t["successes"] += int(ep.success)
            t["episodes"] += 1
        for t in out.values():
            t["success"] = t["successes"] / t["episodes"]
            t["interval95"] = list(wilson_interval(t["successes"], t["episodes"]))
        return out

    @property
    def successes(self) -> int:
        return sum(int(ep.success) for ep in self.episodes)

    @property
    def success_interval(self) -> tuple[float, float]:
        """Wilson 95% interval of the pooled success over every episode (every task has the
        same number of episodes, so the pooled rate is the mean over tasks)."""
        return wilson_interval(self.successes, len(self.episodes))

    @property
    def success_mean(self) -> float:
        """Mean over tasks of the per-task success rate."""
        rates = [t["success"] for t in self.per_task.values()]
        return sum(rates) / len(rates) if rates else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "suite": self.suite,
            "split": self.split,
            "seed": self.seed,
            "episodes_per_task": self.episodes_per_task,
            "seed_set": self.seed_set,
            "success_mean": self.success_mean,
            "successes": self.successes,
            "episodes_total": len(self.episodes),
            "success_interval95": list(self.success_interval),
            "per_task": self.per_task,
            "episodes": [e.to_dict() for e in self.episodes],
            "checkpoint": self.checkpoint.to_dict(),
            "config": self.config,
            "config_sha256": canonical_hash(self.config),
            "latency": self.latency.to_dict(),
            "timing": {"wall_s": self.wall_s, "workers": self.workers,
                       "backend": self.backend},
            "videos": [str(p) for p in self.videos],
            "tags": self.tags,
        }


def evaluate(checkpoint: PolicySource, suite: str, split: str = "train",
             episodes_per_task: int = 20, workers: int = 1, seed: int = 0,
             out_dir: str | Path | None = None, progress: bool = True,
             latency: LatencySetting | None = None, video_episodes: Sequence[int] = (),
             tasks: Sequence[str] | None = None, max_steps: int | None = None,
             env_kwargs: dict[str, Any] | None = None, tags: dict[str, Any] | None = None,
             seed_set: str = "validation", backend: str = "local",
             ray_address: str | None = None, chunk_decay: float | None = None) -> EvalResult:
    """Roll out ``episodes_per_task`` episodes of every task of ``suite`` on ``split``.

    ``checkpoint`` is a checkpoint path, a picklable policy factory, or a live policy (one
    worker). ``video_episodes`` are positions in the episode list (task-major). ``tasks``
    restricts the task list; ``max_steps`` caps episode length (quick checks). ``tags`` are
    stored as they are (the training protocol tags its evaluations with the epoch).
    ``seed_set`` picks the episode seeds: ``validation`` to choose between variants, ``test``
    to report (disjoint; :mod:`mrest.eval.seeds`). ``backend`` is ``local`` (this process or
    a spawned pool) or ``ray`` (on a local Ray of ``workers`` CPUs, or the cluster at
    ``ray_address``); both give the same episodes. ``chunk_decay`` blends a chunking policy's
    chunks with that decay instead of its config's (:func:`mrest.chunks.set_chunk_decay`; a
    live policy passed in keeps it).
    """
    latency = latency or LatencySetting()
    if episodes_per_task < 1:
        raise ConfigError(f"--episodes-per-task must be >= 1, got {episodes_per_task}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    check_backend(backend, ray_address)
    if seed_set not in SEED_SETS:
        raise ConfigError(f"--seeds {seed_set!r}: choose from {list(SEED_SETS)}")
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"--max-steps must be >= 1 (or left out: the suite's episode length), "
                          f"got {max_steps}")
    task_list = _select_tasks(suite_tasks(suite, split), tasks, suite)
    policy, ident = _prepare_policy(checkpoint, suite, workers > 1 or backend == "ray")
    if chunk_decay is not None:  # refused here, before any worker starts; init_worker applies it
        from mrest.chunks import check_chunk_decay

        check_chunk_decay(_chunk_horizon(checkpoint, policy), chunk_decay)
    env_kwargs = {**recorded_env(suite, _trained_task_config(checkpoint, policy)),
                  **dict(env_kwargs or {})}
    _check_compatible(ident, suite, task_list[0], split, env_kwargs, latency)
    jobs = plan_episodes(task_list, episodes_per_task, seed, seed_set)
    out = Path(out_dir) if out_dir is not None else None
    bad_video = [i for i in video_episodes if not 0 <= i < len(jobs)]
    if bad_video:
        raise ConfigError(f"--video-episodes {bad_video}: only {len(jobs)} episodes "
                          f"(0..{len(jobs) - 1})")
    spec = WorkerSpec(suite, split, latency.seconds(), video_orders=frozenset(video_episodes),
                      video_dir=None if out is None or not video_episodes else str(out / "videos"),
                      max_steps=max_steps, env_kwargs=dict(env_kwargs or {}),
                      suite_info=suite_info(suite), chunk_decay=chunk_decay)
    config = {"suite": suite, "split": split, "tasks": task_list, "seed": seed,
              "seed_set": seed_set,
              "episodes_per_task": episodes_per_task, "max_steps": max_steps,
              "env_kwargs": spec.env_kwargs, "latency": latency.to_dict(),
              "chunk_decay": chunk_decay}
    if out is not None:
        from mrest.outputs import mark_if_new

        mark_if_new(out, "eval")
        if spec.video_dir:
            Path(spec.video_dir).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    outputs = _run(checkpoint, policy, spec, jobs, workers, progress, backend, ray_address)
    result = EvalResult(suite, split, seed, episodes_per_task, [r for r, _ in outputs], ident,
                        latency, config, time.perf_counter() - t0, workers,
                        timelines=[tl for _, tl in outputs if tl is not None],
                        tags=dict(tags or {}), seed_set=seed_set, backend=backend)
    if spec.video_dir:
        from mrest.eval.workers import video_path

        result.videos = [video_path(Path(spec.video_dir), jobs[i]) for i in video_episodes]
    if out is not None:
        write_results(result, out)
    return result


def _chunk_horizon(source: PolicySource, policy: StagedPolicy | None) -> int:
    """Actions per chunk of the policy (1: single-step), from the built policy or, for
    parallel workers, the checkpoint's recorded config without loading its weights."""
    if policy is None and is_checkpoint_path(source):
        from mrest.checkpoints.identity import read_checkpoint

        _, doc = read_checkpoint(Path(source))
        return int(doc["config"]["policy"].get("action_chunk", 1))
    blend = getattr(policy if policy is not None else load_policy(source), "chunk_blend", None)
    return 1 if blend is None else blend.horizon


def _prepare_policy(source: PolicySource, suite: str, parallel: bool
                    ) -> tuple[StagedPolicy | None, PolicyIdentity]:
    """The policy for a serial run (None when parallel workers load a checkpoint themselves)
    and its identity. A checkpoint's identity is read from its JSON first, so a wrong suite
    fails before anything heavy is loaded."""
    if isinstance(source, StagedPolicy) and parallel:
        raise ConfigError("a live policy object can only be evaluated with workers=1 and the "
                          "local backend; pass a checkpoint path or a picklable factory for "
                          "parallel or Ray workers")
    if isinstance(source, str | Path):
        ident = identify(source)
        _check_suite(ident, suite)
        return (None if parallel else load_policy(source)), ident
    policy = load_policy(source)
    return policy, identify(source, policy)


def _trained_task_config(source: PolicySource, policy: StagedPolicy | None
                         ) -> dict[str, Any]:
    """The suite config recorded with the policy's training data ({} when none is known)."""
    from mrest.checkpoints.identity import document_task_config, read_checkpoint

    if isinstance(source, str | Path):
        return document_task_config(read_checkpoint(Path(source))[1])
    return document_task_config(getattr(policy, "checkpoint_document", None))


def _select_tasks(all_tasks: list[str], tasks: Sequence[str] | None, suite: str) -> list[str]:
    if not tasks:
        return all_tasks
    unknown = [t for t in tasks if t not in all_tasks]
    if unknown:
        raise SuiteError(f"unknown tasks {unknown} for suite {suite!r}; it has {all_tasks}")
    return list(tasks)


def _check_suite(ident: PolicyIdentity, suite: str) -> None:
    if ident.suite is not None and ident.suite != suite:
        raise SuiteError(f"checkpoint {ident.path or ident.method!r} was trained on suite "
                         f"{ident.suite!r}, not {suite!r}; evaluate it with --suite "
                         f"{ident.suite} or pass a checkpoint trained on {suite!r}")


def _check_compatible(ident: PolicyIdentity, suite: str, task: str, split: str,
                      env_kwargs: dict[str, Any] | None, latency: LatencySetting) -> None:
    _check_suite(ident, suite)
    env = make_env(suite, task, split, env_kwargs)
    try:
        env_streams = dict(env.unwrapped.stream_specs)
    finally:
        env.close()
    stages = ident.stages
    check_streams(ident.streams, stages, env_streams,
                  f"checkpoint {ident.path or ident.method!r}")
    check_stages(latency, [s.name for s in stages])


def _progress(it: Iterable[Any], total: int, enabled: bool, desc: str) -> Iterable[Any]:
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, desc=desc, unit="ep", dynamic_ncols=True)


def _run(source: PolicySource, policy: Any, spec: WorkerSpec, jobs: list[EpisodeJob],
         workers: int, progress: bool, backend: str = "local", ray_address: str | None = None
         ) -> list[tuple[EpisodeResult, dict[str, Any] | None]]:
    """Serial: in this process with ``policy`` (already built). Parallel: spawned workers or
    Ray tasks, each worker building its own from ``source``."""
    desc = f"eval {spec.suite}/{spec.split}"
    if backend == "ray":
        from mrest.distributed.ray_backend import run_ordered

        results = run_ordered(run_job, jobs, workers=min(workers, len(jobs)), init=init_worker,
                              init_args=(source, spec), close=close_worker,
                              address=ray_address)
        return list(_progress(results, len(jobs), progress, desc))
    if workers == 1:
        with torch_threads(1):
            init_worker(source, spec, policy)
            try:
                return list(_progress(map(run_job, jobs), len(jobs), progress, desc))
            finally:
                close_worker()
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(workers, len(jobs)), initializer=init_worker,
                  initargs=(source, spec)) as pool:
        # imap keeps job order, so results line up with the serial run whatever finishes first
        return list(_progress(pool.imap(run_job, jobs, chunksize=1), len(jobs), progress, desc))


def write_results(result: EvalResult, out: Path) -> None:
    """Write ``eval.json`` and ``eval.md`` into ``out``."""
    from mrest.eval.markdown import eval_markdown

    out.mkdir(parents=True, exist_ok=True)
    result.json_path = out / "eval.json"
    result.md_path = out / "eval.md"
    tmp = result.json_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result.to_dict(), indent=1))
    tmp.replace(result.json_path)
    result.md_path.write_text(eval_markdown(result.to_dict()))
    if result.timelines:
        (out / "timeline.json").write_text(json.dumps(result.timelines))


def load_eval_json(path: str | Path) -> dict[str, Any]:
    """Read an ``eval.json`` (raises ResultsError if missing or not one)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ResultsError(f"cannot read eval results {str(p)!r}: {e}") from e
    if not isinstance(data, dict):
        raise ResultsError(f"{str(p)!r} is not an mrest eval.json (a JSON {type(data).__name__}, "
                           "not an object)")
    if data.get("schema") != SCHEMA:
        raise ResultsError(f"{str(p)!r} is not an mrest eval.json (schema {data.get('schema')!r})")
    return data
