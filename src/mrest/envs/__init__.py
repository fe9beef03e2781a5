"""Simulated task suites (MuJoCo + Gymnasium) with native-rate, time-stamped sensor streams.

Importing this package sets ``MUJOCO_GL=egl`` unless already set (headless rendering; import
``mrest.envs`` before ``mujoco``), and registers the Gymnasium ids of every suite in
:mod:`mrest.envs.suites` (e.g. ``gymnasium.make("mrest/Coarse-v0")``).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from mrest.envs import suites  # noqa: E402  (registers the Gymnasium ids)

__all__ = ["suites"]
