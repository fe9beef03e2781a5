"""The one error type for bad input (ground layer: any module may raise it, no upward import).

:class:`UserError` is what the ``mrest`` console script prints as one line, without a
traceback, with exit code 2. ``mrest.cli`` re-exports it.
"""

from __future__ import annotations


class UserError(Exception):
    """An error caused by bad input; printed without a traceback, exit code 2."""
