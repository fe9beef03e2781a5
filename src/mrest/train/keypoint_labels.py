"""Auxiliary keypoint labels from an episode's privileged metadata (training only).

An MT-Coarse episode records its objects (the named one first, with its start ``pose``
``(x, y, yaw)``), its receptacles, the ``goal`` receptacle, and ``target_moved_ns``: when the
named object first left its start pose. So the object's world (x, y) is known exactly at every
image taken before that moment, and the goal's position at every image. Episodes without
these fields (other suites, older recordings) get no labels, which leaves the loss off for them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mrest.models.keypoint import KEYPOINT_NAMES


@dataclass(frozen=True)
class EpisodeKeypoints:
    """World (x, y) per keypoint query of one episode, and until when each holds."""

    xy: np.ndarray
    """(K, 2) float32 metres, in :data:`KEYPOINT_NAMES` order (zeros where unknown)."""
    valid_until_ns: np.ndarray
    """(K,) int64: the label holds for images captured strictly before this time (-1: never;
    int64 max: the whole episode)."""

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """(M,) capture times -> (M, K) bool: which labels hold for an image at each time."""
        return np.asarray(t_ns, dtype=np.int64)[:, None] < self.valid_until_ns[None, :]


ALWAYS = np.iinfo(np.int64).max


def episode_keypoints(meta: dict[str, Any]) -> EpisodeKeypoints:
    """Labels of one episode from its metadata (see the module docstring)."""
    xy = np.zeros((len(KEYPOINT_NAMES), 2), np.float32)
    until = np.full(len(KEYPOINT_NAMES), -1, np.int64)
    objects = meta.get("objects")
    if isinstance(objects, list) and objects and "target_moved_ns" in meta:
        xy[0] = np.asarray(objects[0]["pose"][:2], np.float32)
        moved = meta["target_moved_ns"]
        until[0] = ALWAYS if moved is None else int(moved)
    goal = meta.get("goal")
    receptacles = meta.get("receptacles") or {}
    if goal is not None and goal in receptacles:
        xy[1] = np.asarray(receptacles[goal][:2], np.float32)
        until[1] = ALWAYS
    return EpisodeKeypoints(xy, until)
