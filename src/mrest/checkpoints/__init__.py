"""mrest.checkpoints: a trained policy's checkpoint, written and read by every layer above models.

* :mod:`~mrest.checkpoints.format` -- the directory layouts (checkpoint, model folder) and the
  JSON document; ``CheckpointError``; light.
* :mod:`~mrest.checkpoints.store` -- save (training), find, read, verify and load a policy
  (training, evaluation, the runtime).
* :mod:`~mrest.checkpoints.identity` -- a checkpoint opened from a path a user gave, and what
  results record about the policy in it (``PolicyIdentity``); light, no torch at import.
* :mod:`~mrest.checkpoints.pretrained` -- model folders: :func:`save_pretrained` /
  :func:`from_pretrained` (also importable from here), with the model card of
  :mod:`~mrest.checkpoints.card`; :mod:`~mrest.checkpoints.hub` publishes one (only
  ``mrest push-model`` calls it).
"""

from typing import Any

__all__ = ["from_pretrained", "save_pretrained"]


def __getattr__(name: str) -> Any:
    # lazy, so that importing the light modules above does not import torch
    if name in __all__:
        from mrest.checkpoints import pretrained

        return getattr(pretrained, name)
    raise AttributeError(f"module 'mrest.checkpoints' has no attribute {name!r}")
