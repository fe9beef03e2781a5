"""The paper's evaluation protocol during training.

Every ``every_epochs`` epochs, roll out ``episodes_per_task`` episodes of every train task and
record the mean success; the reported figure is the mean of the ``best_k`` best mean-success
values over training (the paper: every 4 epochs, 20 rollouts per task, mean of the 5 best).

    protocol = TrainingEvalProtocol("coarse", TrainingEvalConfig(), out_dir=run / "protocol")
    for epoch in range(1, epochs + 1):
        train_one_epoch(...)
        protocol.maybe_evaluate(epoch, policy, final=epoch == epochs)
    protocol.summary()["best_k_mean"]

Each evaluation uses the same episode seeds, so epochs are compared on the same episodes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mrest.policy_api import StagedPolicy


@dataclass
class TrainingEvalConfig:
    """When and how the training loop evaluates."""

    every_epochs: int = 4
    """Evaluate after every this many completed epochs (0 = never, except ``final``)."""
    episodes_per_task: int = 20
    """Rollouts per task at each evaluation."""
    best_k: int = 5
    """The summary reports the mean of this many best mean-success values."""
    split: str = "train"
    """Split evaluated on (the paper: the train tasks)."""
    seed: int = 0
    """Evaluation seed (the same episodes at every evaluation)."""
    tasks: tuple[str, ...] | None = None
    """Restrict to these tasks (None = every task of the suite)."""
    max_steps: int | None = None
    """Cap on control steps per episode (None = the environment's limit)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra environment keyword arguments (e.g. the image size the policy was trained on)."""


@dataclass
class EpochEval:
    """One evaluation during training."""

    epoch: int
    """Completed epochs when it ran."""
    success_mean: float
    """Mean over tasks of per-task success."""
    per_task: dict[str, float]
    """task -> success rate."""
    wall_s: float
    """Seconds the evaluation took."""


class TrainingEvalProtocol:
    """Evaluate a live policy every N epochs and keep the history (see module docstring)."""

    def __init__(self, suite: str, config: TrainingEvalConfig | None = None,
                 out_dir: str | Path | None = None, progress: bool = False,
                 resume: bool = True):
        """``resume`` reads the history back from ``out_dir/protocol.json`` (a resumed
        training run keeps the evaluations it made before the interruption)."""
        self.suite = suite
        self.config = config or TrainingEvalConfig()
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.progress = progress
        self.history: list[EpochEval] = self._load_history() if resume else []

    def due(self, epoch: int, final: bool = False) -> bool:
        """Whether ``epoch`` (number of completed epochs, from 1) is an evaluation epoch."""
        every = self.config.every_epochs
        already = any(h.epoch == epoch for h in self.history)
        return not already and (final or (every > 0 and epoch % every == 0))

    def maybe_evaluate(self, epoch: int, policy: StagedPolicy, final: bool = False
                       ) -> EpochEval | None:
        """Evaluate if ``epoch`` is due (or ``final``); returns the evaluation or None.

        The policy is put in eval mode for the rollouts and restored to its previous mode.
        """
        if not self.due(epoch, final):
            return None
        from mrest.eval.evaluate import evaluate

        was_training = bool(getattr(policy, "training", False))
        cfg = self.config
        try:
            result = evaluate(policy, self.suite, cfg.split, cfg.episodes_per_task, workers=1,
                              seed=cfg.seed, out_dir=self._epoch_dir(epoch),
                              progress=self.progress, tasks=cfg.tasks, max_steps=cfg.max_steps,
                              env_kwargs=cfg.env_kwargs, tags={"protocol_epoch": epoch})
        finally:
            if was_training and hasattr(policy, "train"):
                policy.train()
        ev = EpochEval(epoch, result.success_mean,
                       {t: v["success"] for t, v in result.per_task.items()}, result.wall_s)
        self.history.append(ev)
        self._write_summary()
        return ev

    def summary(self) -> dict[str, Any]:
        """History plus the mean of the ``best_k`` best mean-success values."""
        k = self.config.best_k
        best = sorted(self.history, key=lambda h: (-h.success_mean, h.epoch))[:k]
        return {
            "suite": self.suite,
            "config": asdict(self.config),
            "evaluations": [asdict(h) for h in self.history],
            "best_k": k,
            "best_epochs": [h.epoch for h in best],
            "best_k_mean": (sum(h.success_mean for h in best) / len(best)) if best else None,
            "last": asdict(self.history[-1]) if self.history else None,
        }

    def _load_history(self) -> list[EpochEval]:
        f = None if self.out_dir is None else self.out_dir / "protocol.json"
        if f is None or not f.is_file():
            return []
        return [EpochEval(**e) for e in json.loads(f.read_text()).get("evaluations", [])]

    def _epoch_dir(self, epoch: int) -> Path | None:
        return None if self.out_dir is None else self.out_dir / f"epoch{epoch:03d}"

    def _write_summary(self) -> None:
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "protocol.json").write_text(json.dumps(self.summary(), indent=1))
