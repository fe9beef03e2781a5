"""The checkpoint directory and its JSON document: find, read, hash (no torch at import).

A checkpoint directory holds::

    policy.json            format, config, stream and stage specs, normaliser stats, suite
                           metadata, VLM identity (backend, build args, weights hash), progress,
                           and ``weights``: the SHA-256 and size of policy.safetensors
    policy.safetensors     the policy's weights (the frozen VLM is identified, not copied)
    resume.pt              (training only) optimiser / scheduler / RNG state: tensors and plain
                           Python values only, read back with ``torch.load(weights_only=True)``

A *model folder* (:mod:`mrest.checkpoints.pretrained`, ``mrest export-model``) is the same
document and weights under the names a Hugging Face user expects, plus a model card::

    config.json            the checkpoint document (``weights`` names model.safetensors), plus
                           ``training_data`` and ``export`` records
    model.safetensors      the policy's weights, byte for byte those of the checkpoint
    README.md              the generated model card
    eval_results.json      the evaluation results the card states (may be an empty list)

Every reader here takes either layout (:func:`checkpoint_files`); a run's training
``config.json`` (no ``model.safetensors`` beside it, not an ``mrest-policy`` document) is never
mistaken for a model folder. Writing and loading the weights is :mod:`mrest.checkpoints.store`.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from mrest.errors import InputError

FORMAT = "mrest-policy"
FORMAT_VERSION = 1
POLICY_JSON = "policy.json"
POLICY_WEIGHTS = "policy.safetensors"
RESUME_STATE = "resume.pt"
MODEL_JSON = "config.json"
MODEL_WEIGHTS = "model.safetensors"
MODEL_CARD = "README.md"
EVAL_RESULTS = "eval_results.json"


class CheckpointError(InputError):
    """A checkpoint is missing, malformed, does not match this machine's VLM weights, or
    cannot continue the run it is asked to (the message names the file or the difference)."""


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes (read in ``chunk``-byte blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def is_model_folder(directory: str | os.PathLike) -> bool:
    """Whether ``directory`` is a model folder: config.json with model.safetensors beside it,
    or a config.json that is an ``mrest-policy`` document (its weights may be missing)."""
    d = Path(directory)
    if not (d / MODEL_JSON).is_file() or (d / POLICY_JSON).is_file():
        return False
    if (d / MODEL_WEIGHTS).is_file():
        return True
    try:
        doc = json.loads((d / MODEL_JSON).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def checkpoint_files(directory: str | os.PathLike) -> tuple[Path, Path]:
    """(JSON document, weights file) of a checkpoint directory or a model folder."""
    d = Path(directory)
    if is_model_folder(d):
        return d / MODEL_JSON, d / MODEL_WEIGHTS
    return d / POLICY_JSON, d / POLICY_WEIGHTS


def find_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint directory from itself, its policy.json, or a run directory; or a model
    folder from itself or its config.json."""
    p = Path(path)
    json_parent = p.parent if p.name in (POLICY_JSON, MODEL_JSON) else None
    for cand in (p, json_parent, p / "checkpoint"):
        if cand is not None and ((cand / POLICY_JSON).is_file() or is_model_folder(cand)):
            return cand
    raise CheckpointError(f"no mrest checkpoint at {str(p)!r} (expected {POLICY_JSON} in it "
                          f"or in its 'checkpoint' folder, or a model folder's {MODEL_JSON} "
                          f"and {MODEL_WEIGHTS})")


def read_document(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON document of the checkpoint at ``path`` (as :func:`find_checkpoint` finds it)."""
    ckpt = find_checkpoint(path)
    doc_file, _ = checkpoint_files(ckpt)
    try:
        doc = json.loads(doc_file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CheckpointError(f"{doc_file} is unreadable ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CheckpointError(f"{doc_file} is not an {FORMAT!r} document")
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"unsupported checkpoint version {doc.get('format_version')!r}")
    return doc
