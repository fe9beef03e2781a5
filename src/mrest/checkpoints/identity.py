"""A checkpoint as its users meet it: opened from a path, identified in results, loaded.

:class:`PolicyIdentity` is what evaluation results record about a policy: path, SHA-256 of
the weights file and of the canonical config, method name, training seed, suite, stream and
stage specs. Every error is a :class:`~mrest.checkpoints.format.CheckpointError` naming the
checkpoint. Light at import (no torch); loading the policy imports
:mod:`mrest.checkpoints.store`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.checkpoints.format import (
    CheckpointError,
    checkpoint_files,
    find_checkpoint,
    read_document,
    sha256_file,
)
from mrest.policy_api import StagedPolicy
from mrest.streams import StageSpec, StreamSpec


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


def canonical_hash(obj: Any) -> str:
    """SHA-256 of ``obj`` as canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def read_checkpoint(path: Path) -> tuple[Path, dict[str, Any]]:
    """(checkpoint directory, its JSON document); CheckpointError if missing or malformed."""
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        directory = find_checkpoint(path)
        return directory, read_document(directory)
    except CheckpointError:
        raise
    except ValueError as e:  # JSON decode errors
        raise CheckpointError(f"checkpoint {str(path)!r} has an unreadable JSON document: {e}"
                              ) from e


def document_streams(doc: dict[str, Any], where: str) -> dict[str, StreamSpec]:
    """Stream specs recorded in a checkpoint document."""
    try:
        specs = [StreamSpec.from_dict(d) for d in doc["streams"]]
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {where}: bad stream specs ({e})") from e
    return {s.name: s for s in specs}


def document_suite(doc: dict[str, Any]) -> str | None:
    suite = doc.get("suite")
    if isinstance(suite, dict):
        suite = suite.get("name") or suite.get("suite")
    return None if suite is None else str(suite)


def document_task_config(doc: dict[str, Any] | None) -> dict[str, Any]:
    """The suite ``task_config`` a checkpoint document recorded from its training data."""
    suite = (doc or {}).get("suite")
    task = suite.get("task_config") if isinstance(suite, dict) else None
    return dict(task) if isinstance(task, dict) else {}


def checkpoint_identity(path: Path) -> PolicyIdentity:
    """Identity of the checkpoint at ``path``; its weights must match the recorded SHA-256."""
    directory, doc = read_checkpoint(path)
    doc_file, weights = checkpoint_files(directory)
    if not weights.is_file():
        raise CheckpointError(f"checkpoint {str(directory)!r}: weights file {weights.name} "
                              "is missing")
    digest = sha256_file(weights)
    recorded = doc.get("weights") if isinstance(doc.get("weights"), dict) else {}
    if recorded.get("sha256") and recorded["sha256"] != digest:
        what = ("truncated or replaced" if recorded.get("bytes") is not None
                and weights.stat().st_size != int(recorded["bytes"]) else "corrupt or altered")
        raise CheckpointError(f"checkpoint weights {str(weights)!r} do not match the SHA-256 "
                              f"recorded in {doc_file.name}: the file is {what}")
    return document_identity(str(path), digest, doc)


def document_identity(path: str | None, weights_sha256: str | None, doc: dict[str, Any]
                      ) -> PolicyIdentity:
    """Identity from a checkpoint document: method, training seed, suite, streams."""
    seed = doc.get("config", {}).get("train", {}).get("seed")
    return PolicyIdentity(
        path=path, weights_sha256=weights_sha256,
        config_sha256=canonical_hash(doc.get("config", {})),
        method=str(doc.get("method") or doc.get("policy") or "mrest"),
        train_seed=None if seed is None else int(seed), suite=document_suite(doc),
        streams=document_streams(doc, repr(path)), stages=document_stages(doc, repr(path)))


def document_stages(doc: dict[str, Any], where: str) -> tuple[StageSpec, ...]:
    try:
        return tuple(StageSpec.from_dict(d) for d in doc["stages"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {where}: bad stage specs ({e})") from e


def load_checkpoint_policy(path: Path) -> StagedPolicy:
    """The policy of the checkpoint at ``path`` (eval mode; weights verified, never unpickled)."""
    from mrest.checkpoints.store import load_policy

    directory, _doc = read_checkpoint(path)
    return load_policy(directory)
