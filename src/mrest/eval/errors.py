"""The error types of evaluation: what it refuses, naming the suite, the file or the setting."""

from __future__ import annotations

from mrest.errors import InputError


class SuiteError(InputError):
    """An unknown suite, split or task, or a policy whose streams or training suite do not fit
    the suite it is asked to run on."""


class ResultsError(InputError):
    """Evaluation results (a run directory, an ``eval.json``) that are missing or not mrest's."""
