"""Record scripted-expert demonstrations of any registered suite into the multi-rate store.

Attempt ``i`` of a run with base seed ``s`` resets the env with
:func:`mrest.envs.expert_eval.episode_seed` ``(s, i)``. Workers run attempts in parallel and
send finished episodes to the parent, which consumes them **in attempt order** and writes the
first ``episodes`` kept ones; so any number of workers writes exactly the episodes one worker
would. By default only successful expert episodes are kept (``keep_failures`` keeps all). When
appending to a dataset, attempts continue after the last attempt recorded there for the same base
seed, so appending never duplicates an episode.

``backend="ray"`` runs every attempt as a Ray task instead of a pool job
(:mod:`mrest.distributed.ray_backend`); results still arrive in attempt order, and the writer
stays in this process: workers return episodes, the parent commits each attempt once (a worker
that dies is retried by Ray and its lost attempt wrote nothing).

Every stream is recorded at its native rate with its capture times; ``action`` is recorded at
the control tick times ``tau_k`` (the action applied from ``tau_k``).
"""

from __future__ import annotations

import collections
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class BurstConfig:
    """Perturbation bursts while collecting: for ``duration_s`` the env executes a straight
    random motion of ``distance_m`` instead of the expert's motion, while the recorded action
    stays the expert's clean one; then the expert brings the hand back. Per-tick noise
    (``action_noise``) barely moves the hand off its path with an expert that servos its own
    commanded target (it undoes each tick's noise on the next), so demonstrations never show
    the centimetre-scale corrections a policy needs once it arrives beside the object; a burst
    puts the hand there. Bursts only start where the expert says it may be perturbed
    (``expert.perturbable``, e.g. while approaching, not while holding an object)."""

    rate_hz: float = 0.0
    """Expected bursts per second of perturbable time (0 = off)."""
    distance_m: float = 0.015
    """How far a burst moves the commanded target (m)."""
    duration_s: float = 0.2
    """How long a burst lasts (s)."""
    vertical: float = 0.5
    """Vertical share of a burst's direction (0 = horizontal only)."""

    def __post_init__(self) -> None:
        import math

        if not all(math.isfinite(v) for v in (self.rate_hz, self.distance_m, self.duration_s)) \
                or self.rate_hz < 0 or self.distance_m < 0 or self.duration_s <= 0:
            raise ValueError(f"burst rate and distance must be finite and >= 0 and its duration "
                             f"finite and > 0, got "
                             f"rate_hz={self.rate_hz}, distance_m={self.distance_m}, "
                             f"duration_s={self.duration_s}")


@dataclass(frozen=True)
class CollectConfig:
    """What ``mrest collect`` records."""

    suite: str = "coarse"
    """Registered suite name."""
    episodes: int = 10
    """Number of episodes to write."""
    out: str = "data/coarse"
    """Dataset directory (created, or appended to if it exists)."""
    split: str = "train"
    """Object split of every episode."""
    workers: int = 1
    """Parallel worker processes (1 = record in this process)."""
    seed: int = 0
    """Base seed; attempt i uses ``episode_seed(seed, i)``."""
    keep_failures: bool = False
    """Also write episodes in which the expert failed (marked ``meta.success = false``)."""
    max_attempts_factor: float = 3.0
    """Give up after ``episodes * factor + 10`` attempts (a broken expert must not loop)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra constructor kwargs of the suite's env (e.g. ``{"preset": "full"}``)."""
    action_noise: float = 0.0
    """DART-style noise injection: the executed motion is the expert's plus Gaussian noise of
    this std (as a fraction of the action bound per axis); the *recorded* action stays the
    expert's clean one, so demonstrations show how to recover from small drifts (0 = off)."""
    bursts: BurstConfig = field(default_factory=BurstConfig)
    """Perturbation bursts (DART-style, off by default): see :class:`BurstConfig`."""
    backend: str = "local"
    """``local`` (this process or a multiprocessing pool) or ``ray`` (Ray tasks)."""
    ray_address: str | None = None
    """With ``backend="ray"``: the cluster to connect to (None: a local Ray of ``workers``)."""


@dataclass
class EpisodeRecord:
    """One finished episode, every stream at its native rate (picklable, sent by workers)."""

    attempt: int
    seed: int
    instruction: str
    split: str
    task: str
    success: bool
    t_end_ns: int
    meta: dict[str, Any]
    times: dict[str, np.ndarray]
    """stream -> (N,) int64 capture times."""
    data: dict[str, np.ndarray]
    """stream -> (N, *shape) samples."""


def record_episode(env: Any, expert: Any, seed: int, attempt: int,
                   action_noise: float = 0.0, bursts: BurstConfig | None = None
                   ) -> EpisodeRecord:
    """Run the expert for one episode and keep every sample of every stream.

    With ``action_noise > 0`` the env executes a perturbed action (noise seeded by ``seed``)
    while the recorded ``action`` stream holds the expert's clean action (DART).
    """
    perturb = _action_perturber(env, seed, action_noise)
    burst = _Bursts(env, seed, bursts or BurstConfig())
    obs, _ = env.reset(seed=seed)
    expert.reset(env)
    times: dict[str, list[np.ndarray]] = collections.defaultdict(list)
    data: dict[str, list[np.ndarray]] = collections.defaultdict(list)

    def keep(o: dict[str, Any]) -> None:
        for name, s in o.items():
            n = int(s["n"])
            if n:
                times[name].append(s["t_ns"][:n].copy())
                data[name].append(s["data"][:n].copy())

    keep(obs)
    info: dict[str, Any] = {"is_success": False}
    act_t, act = [], []
    while True:
        a = np.asarray(expert.act(env), dtype=np.float32)
        act_t.append(env.time_ns)
        act.append(a)
        executed = burst.apply(a, bool(getattr(expert, "perturbable", True)))
        obs, _, term, trunc, info = env.step(perturb(executed))
        keep(obs)
        if term or trunc:
            break
    times_np = {k: np.concatenate(v) for k, v in times.items()}
    data_np = {k: np.concatenate(v) for k, v in data.items()}
    times_np["action"] = np.asarray(act_t, dtype=np.int64)
    data_np["action"] = np.stack(act).astype(np.float32)
    success = bool(info["is_success"])
    meta = {**env.episode_meta(), "seed": int(seed), "attempt": int(attempt),
            "success": success, "expert": type(expert).__name__,
            "action_noise": float(action_noise), "bursts": burst.count}
    return EpisodeRecord(attempt, int(seed), env.instruction, env.split, env.task, success,
                         int(env.time_ns), meta, times_np, data_np)


def _action_perturber(env: Any, seed: int, noise: float):
    """``a -> a + noise`` on the continuous (motion) dims, clipped to the action space."""
    if noise < 0:
        raise ValueError(f"action_noise must be >= 0, got {noise}")
    if noise == 0:
        return lambda a: a
    space = env.action_space
    low, high = np.asarray(space.low, np.float32), np.asarray(space.high, np.float32)
    scale = (high - low) / 2 * noise
    # The last action dim is the gripper command in every suite (delta motion + gripper): it
    # stays the expert's, since noise there only drops grasps.
    scale[-1] = 0.0
    rng = np.random.default_rng([int(seed), 0xDA27])

    def perturb(a: np.ndarray) -> np.ndarray:
        return np.clip(a + rng.normal(size=a.shape).astype(np.float32) * scale, low, high)

    return perturb


class _Bursts:
    """Replaces the expert's motion by a straight random one during bursts (BurstConfig)."""

    def __init__(self, env: Any, seed: int, cfg: BurstConfig):
        self.cfg = cfg
        hz = float(env.control_hz)
        self.ticks = max(1, round(cfg.duration_s * hz))
        self.p_start = cfg.rate_hz / hz
        self.left = 0
        self.step = np.zeros(3, np.float32)
        self.count = 0
        self.rng = np.random.default_rng([int(seed), 0xB5])

    def apply(self, a: np.ndarray, perturbable: bool) -> np.ndarray:
        if self.left == 0 and perturbable and self.p_start > 0 and \
                self.rng.random() < self.p_start:
            d = self.rng.normal(size=3)
            d[2] *= self.cfg.vertical
            d /= max(float(np.linalg.norm(d)), 1e-9)
            self.step = (d * self.cfg.distance_m / self.ticks).astype(np.float32)
            self.left, self.count = self.ticks, self.count + 1
        if self.left == 0:
            return a
        self.left -= 1
        out = a.copy()
        out[:3] = self.step  # the gripper command stays the expert's
        return out


# --------------------------------------------------------------------------- workers

_WORKER: dict[str, Any] = {}


def _worker_init(suite: str, split: str, env_kwargs: dict[str, Any],
                 record: dict[str, Any] | None, one_thread: bool = False,
                 action_noise: float = 0.0, bursts: BurstConfig | None = None) -> None:
    if one_thread:  # K workers on K cores: no extra BLAS / software-GL raster threads each
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        os.environ.setdefault("LP_NUM_THREADS", "0")  # llvmpipe: rasterise in this thread
    from mrest.envs.suites import make_env_from_record, make_expert

    env = make_env_from_record(suite, record, split=split, **env_kwargs)
    _WORKER.update(env=env, expert=make_expert(suite, env), action_noise=action_noise,
                   bursts=bursts)


def _worker_run(args: tuple[int, int]) -> EpisodeRecord:
    attempt, seed = args
    return record_episode(_WORKER["env"], _WORKER["expert"], seed, attempt,
                          _WORKER["action_noise"], _WORKER["bursts"])


def _worker_close() -> None:
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()


def _attempt_results(cfg: CollectConfig, first_attempt: int, max_attempts: int,
                     record: dict[str, Any] | None):
    """Yield EpisodeRecords in attempt order, running ``cfg.workers`` processes if > 1 (or
    Ray tasks with ``cfg.backend == "ray"``)."""
    from mrest.envs.expert_eval import episode_seed

    attempts = ((i, episode_seed(cfg.seed, i))
                for i in range(first_attempt, first_attempt + max_attempts))
    init_args = (cfg.suite, cfg.split, cfg.env_kwargs, record, True, cfg.action_noise,
                 cfg.bursts)
    if cfg.backend == "ray":
        from mrest.distributed.ray_backend import run_ordered

        yield from run_ordered(_worker_run, attempts, workers=cfg.workers, init=_worker_init,
                               init_args=init_args, close=_worker_close,
                               address=cfg.ray_address)
        return
    from mrest.distributed.local_backend import run_ordered_local

    # a serial run renders in this process with torch's threads left alone; pool workers
    # keep to one thread each
    serial = (cfg.suite, cfg.split, cfg.env_kwargs, record, False, cfg.action_noise,
              cfg.bursts)
    yield from run_ordered_local(_worker_run, attempts, workers=cfg.workers, init=_worker_init,
                                 init_args=init_args, close=_worker_close,
                                 serial_init_args=serial)


def next_attempt(writer: Any, base_seed: int) -> int:
    """The first attempt number not yet in ``writer``'s dataset for ``base_seed`` (appending
    continues the attempt sequence, so new episodes get new seeds)."""
    from mrest.data.store import Dataset

    if writer.num_episodes == 0:
        return 0
    ds = Dataset.open(writer.path, validate=False)
    done = [int(e.meta.get("attempt", -1)) for e in ds.episodes
            if e.meta.get("base_seed") == base_seed]
    return max(done, default=-1) + 1


def collect(cfg: CollectConfig, progress: bool = True) -> dict[str, Any]:
    """Record ``cfg.episodes`` expert episodes into ``cfg.out``; returns a summary.

    Appending to a dataset without naming a suite preset rebuilds the env from the dataset's
    own suite record, so the new episodes are configured as the old ones were."""
    from mrest.data.store import DatasetWriter
    from mrest.distributed.backend import check_backend
    from mrest.envs.suites import make_env_from_record

    check_backend(cfg.backend, cfg.ray_address)
    record = None if "preset" in cfg.env_kwargs else _recorded_task_config(cfg)
    probe = make_env_from_record(cfg.suite, record, split=cfg.split, **cfg.env_kwargs)
    streams = list(probe.stream_specs.values())
    suite_meta = {"name": cfg.suite, **probe.suite_metadata()}  # "name": what readers show
    probe.close()
    max_attempts = int(cfg.episodes * cfg.max_attempts_factor) + 10
    written, attempts, successes = 0, 0, 0
    with DatasetWriter.open_or_create(Path(cfg.out), streams, suite_meta) as writer:
        first = next_attempt(writer, cfg.seed)
        bar = _progress(cfg.episodes, progress)
        results = _attempt_results(cfg, first, max_attempts, record)
        committed: set[int] = set()  # attempts written: each at most once, whoever ran it
        try:
            for rec in results:
                if rec.attempt in committed:
                    continue
                attempts += 1
                successes += rec.success
                if rec.success or cfg.keep_failures:
                    write_episode(writer, rec, cfg.seed)
                    committed.add(rec.attempt)
                    written += 1
                    bar.update(1)
                bar.set_postfix(expert_success=f"{successes}/{attempts}")
                if written >= cfg.episodes:
                    break
        finally:
            results.close()
            bar.close()
    return {"out": str(cfg.out), "written": written, "attempts": attempts,
            "expert_success_rate": successes / max(attempts, 1), "first_attempt": first}


def _recorded_task_config(cfg: CollectConfig) -> dict[str, Any] | None:
    """The suite config an existing dataset at ``cfg.out`` recorded (None: new, or another
    suite, which the writer then refuses with its own message)."""
    from mrest.data.store import Dataset

    try:
        suite = Dataset.open(cfg.out, validate=False).suite
    except Exception:  # noqa: BLE001 - no dataset there yet (or unreadable: the writer says)
        return None
    if suite.get("name") != cfg.suite:
        return None
    return dict(suite.get("task_config") or {}) or None


def write_episode(writer: Any, rec: EpisodeRecord, base_seed: int) -> None:
    """Commit one recorded episode to ``writer``, tagged with the collection's base seed."""
    with writer.episode(rec.instruction, rec.split, rec.task,
                        {**rec.meta, "base_seed": int(base_seed)}) as ep:
        for name, t in rec.times.items():
            ep.add_many(name, t, rec.data[name])
        ep.commit(rec.t_end_ns)


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="ep", desc="collect", disable=not enabled, dynamic_ncols=True)
