"""mrest: multi-resolution sensing for real-time, language-conditioned robot control.

Importing it registers the Gymnasium ids of the built-in suites (``mrest/Coarse-v0``, ...)
with entry-point strings, so ``gymnasium.make("mrest/Coarse-v0")`` works after ``import mrest``
without importing MuJoCo or torch until an env is made (:mod:`mrest.registration`).
"""

__version__ = "0.1.0"

from mrest.registration import register_gym_ids as _register_gym_ids  # noqa: E402

_register_gym_ids()
