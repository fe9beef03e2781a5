"""Auxiliary keypoint labels: read from episode metadata, valid only while they are true."""

from __future__ import annotations

import numpy as np

from mrest.train.keypoint_labels import ALWAYS, episode_keypoints

META = {"task": "pick_place", "goal": "plate", "target_moved_ns": 1_000,
        "receptacles": {"bin": [0.5, 0.22], "plate": [0.45, -0.2]},
        "objects": [{"category": "block", "pose": [0.41, 0.05, 0.3]},
                    {"category": "mug", "pose": [0.6, -0.1, 0.0]}]}


def test_target_and_goal_labels_and_their_validity():
    kp = episode_keypoints(META)
    np.testing.assert_allclose(kp.xy, [[0.41, 0.05], [0.45, -0.2]], rtol=1e-6)
    assert kp.valid_until_ns.tolist() == [1_000, ALWAYS]
    # images captured before the object moved label it; the goal holds throughout
    assert kp.at(np.array([0, 999, 1_000, 5_000])).tolist() == [
        [True, True], [True, True], [False, True], [False, True]]


def test_object_that_never_moved_and_task_without_goal():
    kp = episode_keypoints({**META, "goal": None, "target_moved_ns": None})
    assert kp.at(np.array([10**12])).tolist() == [[True, False]]


def test_episodes_without_privileged_fields_get_no_labels():
    assert not episode_keypoints({"task": "pick_up"}).at(np.array([0])).any()
    older = {k: v for k, v in META.items() if k != "target_moved_ns"}  # recorded before it
    assert episode_keypoints(older).at(np.array([0])).tolist() == [[False, True]]
    assert episode_keypoints({**META, "goal": "shelf"}).at(np.array([0])).tolist() == [
        [True, False]]
