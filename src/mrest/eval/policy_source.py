"""Where an evaluation gets its policy from, and how that policy is identified in results.

A :data:`PolicySource` is a checkpoint path (the CLI; every worker loads it itself), a picklable
zero-argument factory (tests, benchmarks), or a live policy object (in-process evaluation during
training; one worker only). :class:`~mrest.checkpoints.identity.PolicyIdentity` is what
``eval.json`` records about it: path, SHA-256 of the weights file and of the canonical config,
method name and training seed.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from mrest.checkpoints.identity import (
    PolicyIdentity,
    checkpoint_identity,
    document_identity,
    load_checkpoint_policy,
)
from mrest.policy_api import StagedPolicy

PolicyFactory = Callable[[], StagedPolicy]
PolicySource = str | Path | PolicyFactory | StagedPolicy


def is_checkpoint_path(source: PolicySource) -> bool:
    return isinstance(source, str | Path)


def load_policy(source: PolicySource) -> StagedPolicy:
    """Build the policy a source names, in eval mode (weights-only loading for checkpoints)."""
    if is_checkpoint_path(source):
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
        return checkpoint_identity(Path(source))
    if policy is None:
        policy = load_policy(source)
    doc = getattr(policy, "checkpoint_document", None)
    if isinstance(doc, dict):  # a live policy that came from a checkpoint
        return document_identity(None, None, doc)
    # factories may name their method and seed (attributes), else the factory's name
    name = (getattr(source, "method", None) or getattr(source, "__qualname__", None)
            or type(policy).__name__)
    seed = getattr(source, "train_seed", None)
    return PolicyIdentity(None, None, None, str(name), None if seed is None else int(seed),
                          None, dict(policy.streams), tuple(policy.stages))
