"""Error types for bad input (ground layer: any module may import them, no upward import).

Library layers raise their own subclasses of :class:`InputError` (a ``ValueError``):
:class:`ConfigError` here, ``CheckpointError`` (:mod:`mrest.checkpoints.format`),
``DatasetError`` (:mod:`mrest.data.errors`), ``SuiteError`` and ``ResultsError``
(:mod:`mrest.eval.errors`), ``OutputPathError`` (:mod:`mrest.outputs`). Their message says
what is wrong and where (the file, the setting, the flag).

:class:`UserError` belongs to the command line: the ``mrest`` commands raise it for a bad
option. The ``mrest`` console script (:func:`mrest.cli.main`) prints either kind as one line,
without a traceback, with exit code 2.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input found by a library layer: a missing or malformed file, an unknown name, a
    value out of range. The ``mrest`` CLI prints it as a user error (exit code 2)."""


class ConfigError(InputError):
    """A setting that cannot be used: out of range, unknown, or naming something this
    machine lacks (a device, a stage)."""


class UserError(Exception):
    """A bad command line, raised by the ``mrest`` commands; printed without a traceback,
    exit code 2."""


USER_ERRORS: tuple[type[Exception], ...] = (UserError, InputError)
"""What a command-line entry point prints as one line with exit code 2."""
