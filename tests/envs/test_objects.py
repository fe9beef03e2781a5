"""The procedural object library and the corpus renderer."""

from __future__ import annotations

import numpy as np
import pytest

import mrest.envs  # noqa: F401
from mrest.envs import objects as lib
from mrest.envs.objects import ObjectSpec, render_scene


def test_object_spec_validates_and_round_trips():
    o = ObjectSpec("mug", "teal", "large", "stripes")
    assert ObjectSpec.from_dict(o.to_dict()) == o
    assert o.description == "teal mug"
    with pytest.raises(ValueError):
        ObjectSpec("teapot", "red")
    with pytest.raises(ValueError):
        ObjectSpec("block", "chartreuse")


def test_every_object_fits_the_open_gripper():
    for cat in lib.CATEGORIES:
        for size in lib.SIZES:
            fp = ObjectSpec(cat, "red", size).footprint
            assert 2 * fp.half_y < 0.07, (cat, size)  # the gripper opens to 8 cm
            assert 0 < fp.grasp_z < fp.height


def test_sample_object_draws_from_the_split():
    rng = np.random.default_rng(0)
    for split in lib.SPLITS:
        for _ in range(20):
            assert lib.object_split(lib.sample_object(rng, split)) == split


def test_render_scene_shows_the_objects_in_their_colours():
    poses = [(0.5, 0.0, 0.0)]
    red = render_scene([ObjectSpec("block", "red", "large")], poses, size=(48, 64))
    blue = render_scene([ObjectSpec("block", "blue", "large")], poses, size=(48, 64))
    empty = render_scene([], [], size=(48, 64))
    assert red.shape == (48, 64, 3) and red.dtype == np.uint8
    diff_red = np.abs(red.astype(int) - empty).sum(-1) > 30
    assert diff_red.sum() > 10  # the block is visible
    r = red[diff_red].mean(0)
    b = blue[diff_red].mean(0)
    assert r[0] > r[2] and b[2] > b[0]
    with pytest.raises(ValueError):
        render_scene([ObjectSpec("block", "red")], [])
