"""The checkpoint directory and its JSON document: find, read, hash (no torch at import).

A checkpoint directory holds::

    policy.json            format, config, stream and stage specs, normaliser stats, suite
                           metadata, VLM identity (backend, build args, weights hash), progress,
                           and ``weights``: the SHA-256 and size of policy.safetensors
    policy.safetensors     the policy's weights (the frozen VLM is identified, not copied)
    resume.pt              (training only) optimiser / scheduler / RNG state: tensors and plain
                           Python values only, read back with ``torch.load(weights_only=True)``

Writing and loading the weights is :mod:`mrest.checkpoints.store`.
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


def find_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint directory from itself, its policy.json, or a run directory."""
    p = Path(path)
    for cand in (p, p.parent if p.name == POLICY_JSON else None, p / "checkpoint"):
        if cand is not None and (cand / POLICY_JSON).is_file():
            return cand
    raise CheckpointError(f"no mrest checkpoint at {str(p)!r} (expected {POLICY_JSON} in it "
                          f"or in its 'checkpoint' folder)")


def read_document(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON document of the checkpoint at ``path`` (as :func:`find_checkpoint` finds it)."""
    ckpt = find_checkpoint(path)
    try:
        doc = json.loads((ckpt / POLICY_JSON).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CheckpointError(f"{ckpt / POLICY_JSON} is unreadable ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CheckpointError(f"{ckpt / POLICY_JSON} is not an {FORMAT!r} document")
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"unsupported checkpoint version {doc.get('format_version')!r}")
    return doc
