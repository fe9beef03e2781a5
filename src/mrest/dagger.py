"""DAgger collection: a trained policy drives, the scripted expert labels (Ross et al., 2011).

Behaviour cloning on expert demonstrations only ever sees the states the expert visits; the
expert flies straight to the object, so the demonstrations never show the hand beside an
object with the correction that brings it back, and a policy that arrives a few centimetres off
(the measured failure on MT-Coarse) has nothing to imitate. Here the policy's own actions move
the robot, exactly as in simulated evaluation (the same :class:`VirtualClockRunner`, the same
schedule rule, the same chunk blending), while the suite's scripted expert, which re-reads the
privileged state every tick, supplies the label: the recorded ``action`` stream holds the
expert's action at every control tick, the executed one is the policy's. The new episodes are
appended to an existing dataset; training on the aggregate is the next DAgger iteration.

``expert_share`` (DAgger's beta) executes the expert's action instead of the policy's on that
share of control ticks (0: the policy alone, the usual choice after the first iteration).

Episode seeds come from :func:`mrest.envs.expert_eval.episode_seed` with their own base seed
(32-bit, so never an evaluation seed, :mod:`mrest.eval.seeds`); every episode is kept, failed or
not, since a failed rollout's states are the ones worth labelling.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mrest.distributed.local_backend import run_ordered_local
from mrest.envs.collect import EpisodeRecord


@dataclass(frozen=True)
class DaggerConfig:
    """One round of DAgger collection into an existing dataset."""

    checkpoint: Path
    """Policy checkpoint (directory or ``checkpoint/`` inside a run) that drives."""
    out: Path
    """Existing dataset of the same suite; the new episodes are appended (never overwritten)."""
    episodes: int
    """Episodes to append."""
    seed: int = 1_000_003
    """Base seed of the episode seeds; keep it apart from the demonstrations' ``--seed``."""
    expert_share: float = 0.0
    """Share of control ticks on which the expert's action is executed (DAgger's beta)."""
    workers: int = 1
    """Parallel processes (each loads the policy and builds one env)."""
    split: str = "train"
    """Suite split the episodes are drawn from."""
    max_steps: int | None = None
    """Cap on control ticks per episode (None: the env's own time limit)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not 0.0 <= self.expert_share <= 1.0:
            raise ValueError(f"expert_share must be in [0, 1], got {self.expert_share}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


def dagger_episode(env: Any, expert: Any, policy: Any, seed: int, attempt: int,
                   expert_share: float = 0.0, max_steps: int | None = None) -> EpisodeRecord:
    """Roll the policy out for one episode on the virtual clock; record every stream sample and,
    as the ``action`` stream, the expert's label at every control tick."""
    from mrest.eval.rollout import hold_action, new_samples, sim_time_ns
    from mrest.runtime.stepper import VirtualClockRunner

    rng = np.random.default_rng([int(seed), 0xDA66])
    obs, _ = env.reset(seed=int(seed))
    expert.reset(env)
    u = env.unwrapped
    specs = dict(u.stream_specs)
    runner = VirtualClockRunner(policy, specs, instruction=u.instruction)
    policy.reset()
    times: dict[str, list[int]] = collections.defaultdict(list)
    data: dict[str, list[np.ndarray]] = collections.defaultdict(list)

    def keep(o: dict[str, Any]) -> None:
        for name, t_ns, sample in new_samples(o, specs):
            runner.observe(name, t_ns, sample)
            times[name].append(t_ns)
            data[name].append(np.array(sample))

    keep(obs)
    policy_ticks, info = 0, {}
    while True:
        t_ns = sim_time_ns(env)
        label = np.asarray(expert.act(env), dtype=np.float32)
        action = runner.step_until(t_ns)
        if rng.random() < expert_share:
            executed = label
        else:
            executed = hold_action(env) if action is None else np.asarray(action, np.float32)
            policy_ticks += 1
        times["action"].append(t_ns)
        data["action"].append(label)
        obs, _r, term, trunc, info = env.step(executed)
        keep(obs)
        if term or trunc or (max_steps is not None and len(times["action"]) >= max_steps):
            break
    success = bool(u.is_success())
    meta = {**u.episode_meta(), "seed": int(seed), "attempt": int(attempt), "success": success,
            "expert": type(expert).__name__, "dagger": {
                "expert_follows_state": bool(getattr(expert, "follow_state", False)),
                "expert_share": float(expert_share),
                "policy_ticks": int(policy_ticks), "ticks": len(times["action"])}}
    return EpisodeRecord(attempt, int(seed), u.instruction, u.split, u.task, success,
                         int(u.time_ns), meta,
                         {k: np.asarray(v, dtype=np.int64) for k, v in times.items()},
                         {k: np.stack(v) for k, v in data.items()})


# --------------------------------------------------------------------------- workers

_WORKER: dict[str, Any] = {}


def _worker_init(checkpoint: str, suite: str, record: dict[str, Any] | None, split: str,
                 expert_share: float, max_steps: int | None) -> None:
    import torch

    from mrest.envs.suites import make_env_from_record, make_expert
    from mrest.eval.policy_source import load_policy

    torch.set_num_threads(1)
    env = make_env_from_record(suite, record, split=split)
    expert = make_expert(suite, env)
    if hasattr(expert, "follow_state"):  # its phase follows the states the policy reaches
        expert.follow_state = True
    _WORKER.update(env=env, expert=expert, policy=load_policy(checkpoint),
                   expert_share=expert_share, max_steps=max_steps)


def _worker_run(args: tuple[int, int]) -> EpisodeRecord:
    attempt, seed = args
    return dagger_episode(_WORKER["env"], _WORKER["expert"], _WORKER["policy"], seed, attempt,
                          _WORKER["expert_share"], _WORKER["max_steps"])


def _worker_close() -> None:
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()
    _WORKER.clear()


def _records(cfg: DaggerConfig, suite: str, record: dict[str, Any] | None, first: int
             ) -> Iterator[EpisodeRecord]:
    """EpisodeRecords in attempt order, from ``cfg.workers`` processes if > 1."""
    from mrest.envs.expert_eval import episode_seed

    attempts = [(i, episode_seed(cfg.seed, i)) for i in range(first, first + cfg.episodes)]
    init_args = (str(cfg.checkpoint), suite, record, cfg.split, cfg.expert_share,
                 cfg.max_steps)
    yield from run_ordered_local(_worker_run, attempts, workers=cfg.workers,
                                 init=_worker_init, init_args=init_args, close=_worker_close)


def collect_dagger(cfg: DaggerConfig, progress: bool = True) -> dict[str, Any]:
    """Append ``cfg.episodes`` policy-driven, expert-labelled episodes to ``cfg.out``."""
    from tqdm import tqdm

    from mrest.checkpoints.identity import checkpoint_identity
    from mrest.data import layout
    from mrest.data.errors import DatasetError
    from mrest.data.store import Dataset, DatasetWriter
    from mrest.envs.collect import next_attempt, write_episode

    if not (Path(cfg.out) / layout.META_FILE).is_file():
        raise DatasetError("DAgger appends to an existing dataset of the policy's suite (make "
                           "one with `mrest collect`, or copy the demonstrations)", path=cfg.out)
    ds = Dataset.open(cfg.out, validate=False)
    suite = str(ds.suite.get("name"))
    record = dict(ds.suite.get("task_config") or {}) or None
    identity = checkpoint_identity(Path(cfg.checkpoint))
    if identity.suite is not None and identity.suite != suite:
        raise DatasetError(f"the policy was trained on suite {identity.suite!r}, the dataset "
                           f"records {suite!r}", path=cfg.out)
    written = successes = 0
    with DatasetWriter.open_append(Path(cfg.out), list(ds.streams.values())) as writer:
        first = next_attempt(writer, cfg.seed)
        bar = tqdm(total=cfg.episodes, unit="ep", desc="dagger", disable=not progress,
                   dynamic_ncols=True)
        records = _records(cfg, suite, record, first)
        try:
            for rec in records:
                rec.meta["dagger"]["checkpoint_sha256"] = identity.weights_sha256
                write_episode(writer, rec, cfg.seed)
                written += 1
                successes += rec.success
                bar.update(1)
                bar.set_postfix(policy_success=f"{successes}/{written}")
        finally:
            records.close()
            bar.close()
    return {"out": str(cfg.out), "written": written, "first_attempt": first,
            "policy_success_rate": successes / max(written, 1),
            "checkpoint": str(cfg.checkpoint)}


# --------------------------------------------------------------------------- command


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "dagger", help="append policy-driven, expert-labelled episodes to a dataset (DAgger)",
        description="One DAgger round: the checkpoint's policy drives the simulated robot as in "
                    "`mrest eval` (same schedule, same chunk blending) while the suite's "
                    "scripted expert labels every control tick; the episodes (failed ones too) "
                    "are appended to an existing dataset. Train on the result for the next "
                    "round.")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint or run directory")
    p.add_argument("--out", required=True, help="existing dataset to append to")
    p.add_argument("--episodes", type=int, required=True, help="episodes to append")
    p.add_argument("--seed", type=int, default=DaggerConfig.seed,
                   help=f"base episode seed (default: {DaggerConfig.seed}; keep it apart from "
                        "the demonstrations' collection seed)")
    p.add_argument("--expert-share", type=float, default=0.0, metavar="BETA",
                   help="share of control ticks on which the expert's action is executed "
                        "instead of the policy's (DAgger's beta; default: 0)")
    p.add_argument("--split", default="train", help="suite split (default: train)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default: 1)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cap on control ticks per episode (default: the env's time limit)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _run(args: Any) -> int:
    import json

    from mrest.cli import UserError

    try:
        cfg = DaggerConfig(Path(args.checkpoint), Path(args.out),
                           args.episodes, args.seed, args.expert_share, args.workers,
                           args.split, args.max_steps)
    except ValueError as e:
        raise UserError(str(e)) from e
    print(json.dumps(collect_dagger(cfg, progress=not args.no_progress), indent=1))
    return 0
