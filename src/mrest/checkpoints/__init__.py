"""mrest.checkpoints: a trained policy's checkpoint, written and read by every layer above models.

* :mod:`~mrest.checkpoints.store` -- the format: save (training), find, read, verify and load a
  policy (training, evaluation, the runtime); ``CheckpointError``.
* :mod:`~mrest.checkpoints.identity` -- a checkpoint opened from a path a user gave, and what
  results record about the policy in it (``PolicyIdentity``); light, no torch at import.
"""
