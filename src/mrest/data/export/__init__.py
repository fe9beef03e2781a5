"""Interop with other dataset formats, by export and import (the multi-rate store stays the
source of truth): :mod:`mrest.data.export.lerobot` (LeRobot v3.0 out) and
:mod:`mrest.data.export.lerobot_import` (LeRobot v3.0 in), over the layout helpers of
:mod:`mrest.data.export.lerobot_format`."""
