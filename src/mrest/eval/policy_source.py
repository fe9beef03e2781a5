"""Where an evaluation gets its policy from, and how that policy is identified in results.

A :data:`PolicySource` is a checkpoint path (the CLI; every worker loads it itself), a picklable
zero-argument factory (tests, benchmarks), or a live policy object (in-process evaluation during
training; one worker only). :class:`PolicyIdentity` is what ``eval.json`` records about it:
path, SHA-256 of the weights file and of the canonical config, method name and training seed.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.policy_api import StagedPolicy
from mrest.streams import StageSpec, StreamSpec

PolicyFactory = Callable[[], StagedPolicy]
PolicySource = str | Path | PolicyFactory | StagedPolicy


@dataclass(frozen=True)
class PolicyIdentity:
    """What results record about the evaluated policy."""

    path: str | None
    """Checkpoint path as given (None for a factory or live policy)."""
    weights_sha256: str | None
    """SHA-256 of the weights file (None when not loaded from a file)."""
    config_sha256: str | None
    """SHA-256 of the checkpoint config JSON, canonicalised (sorted keys)."""
    method: str
    """Method name (from the checkpoint config; the factory/class name otherwise)."""
    train_seed: int | None
    """Training seed from the checkpoint config, if it records one."""
    suite: str | None = None
    """Suite the checkpoint was trained on, if it records one."""
    streams: dict[str, StreamSpec] = field(default_factory=dict)
    """Stream specs the policy was trained on."""
    stages: tuple[StageSpec, ...] = ()
    """Stage specs of the policy (rates, inputs, latencies as trained)."""

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "weights_sha256": self.weights_sha256,
                "config_sha256": self.config_sha256, "method": self.method,
                "train_seed": self.train_seed, "suite": self.suite,
                "streams": {n: s.to_dict() for n, s in sorted(self.streams.items())},
                "stages": [s.to_dict() for s in self.stages]}


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def canonical_hash(obj: Any) -> str:
    """SHA-256 of ``obj`` as canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def is_checkpoint_path(source: PolicySource) -> bool:
    return isinstance(source, str | Path)


def load_policy(source: PolicySource) -> StagedPolicy:
    """Build the policy a source names, in eval mode (weights-only loading for checkpoints)."""
    if is_checkpoint_path(source):
        from mrest.eval.checkpoint_io import load_checkpoint_policy

        policy = load_checkpoint_policy(Path(source))
    elif isinstance(source, StagedPolicy):
        policy = source
    else:
        policy = source()
    if hasattr(policy, "eval"):
        policy.eval()
    return policy


def identify(source: PolicySource, policy: StagedPolicy | None = None) -> PolicyIdentity:
    """Identity of a source; ``policy`` (already built) supplies stream specs for non-files."""
    if is_checkpoint_path(source):
        from mrest.eval.checkpoint_io import checkpoint_identity

        return checkpoint_identity(Path(source))
    if policy is None:
        policy = load_policy(source)
    doc = getattr(policy, "checkpoint_document", None)
    if isinstance(doc, dict):  # a live policy that came from a checkpoint
        from mrest.eval.checkpoint_io import document_identity

        return document_identity(None, None, doc)
    # factories may name their method and seed (attributes), else the factory's name
    name = (getattr(source, "method", None) or getattr(source, "__qualname__", None)
            or type(policy).__name__)
    seed = getattr(source, "train_seed", None)
    return PolicyIdentity(None, None, None, str(name), None if seed is None else int(seed),
                          None, dict(policy.streams), tuple(policy.stages))
