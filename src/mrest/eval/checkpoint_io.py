"""Checkpoints as evaluation sees them: locate, identify, load (via ``mrest.train.checkpoint``).

A checkpoint directory holds ``policy.json`` (config, stream and stage specs, normaliser stats,
suite metadata, the SHA-256 and size of the weights) and ``policy.safetensors``; loading never
unpickles, and the weights are checked against the recorded hash before they are used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mrest.cli import UserError
from mrest.eval.policy_source import PolicyIdentity, canonical_hash, sha256_file
from mrest.policy_api import StagedPolicy
from mrest.streams import StageSpec, StreamSpec


def read_checkpoint(path: Path) -> tuple[Path, dict[str, Any]]:
    """(checkpoint directory, its JSON document); UserError if missing or malformed."""
    from mrest.train.checkpoint import CheckpointError, find_checkpoint, read_document

    if not path.exists():
        raise UserError(f"checkpoint {str(path)!r} does not exist")
    try:
        directory = find_checkpoint(path)
        return directory, read_document(directory)
    except CheckpointError as e:
        raise UserError(str(e)) from e
    except ValueError as e:  # JSON decode errors
        raise UserError(f"checkpoint {str(path)!r} has an unreadable policy.json: {e}") from e


def document_streams(doc: dict[str, Any], where: str) -> dict[str, StreamSpec]:
    """Stream specs recorded in a checkpoint document."""
    try:
        specs = [StreamSpec.from_dict(d) for d in doc["streams"]]
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"checkpoint {where}: bad stream specs ({e})") from e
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
    from mrest.train.checkpoint import POLICY_WEIGHTS

    directory, doc = read_checkpoint(path)
    weights = directory / POLICY_WEIGHTS
    if not weights.is_file():
        raise UserError(f"checkpoint {str(directory)!r}: weights file {POLICY_WEIGHTS} is missing")
    digest = sha256_file(weights)
    recorded = doc.get("weights") if isinstance(doc.get("weights"), dict) else {}
    if recorded.get("sha256") and recorded["sha256"] != digest:
        what = ("truncated or replaced" if recorded.get("bytes") is not None
                and weights.stat().st_size != int(recorded["bytes"]) else "corrupt or altered")
        raise UserError(f"checkpoint weights {str(weights)!r} do not match the SHA-256 recorded "
                        f"in policy.json: the file is {what}")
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
        raise UserError(f"checkpoint {where}: bad stage specs ({e})") from e


def load_checkpoint_policy(path: Path) -> StagedPolicy:
    from mrest.train.checkpoint import CheckpointError, load_policy

    directory, _doc = read_checkpoint(path)
    try:
        return load_policy(directory)
    except CheckpointError as e:
        raise UserError(str(e)) from e
