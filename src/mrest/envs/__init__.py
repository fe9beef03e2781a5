"""Simulated task suites (MuJoCo + Gymnasium) with native-rate, time-stamped sensor streams.

Importing this package sets ``MUJOCO_GL=egl`` unless already set (headless rendering), before
MuJoCo is imported anywhere, and registers the Gymnasium ids of every suite (see
:mod:`mrest.envs.suites`).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
