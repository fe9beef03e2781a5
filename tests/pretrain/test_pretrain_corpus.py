"""Corpus scenes, captions and renders of mini pretraining."""

from __future__ import annotations

import numpy as np
import pytest

from mrest.pretrain import vocab
from mrest.pretrain.corpus import patch_coverage, render_corpus
from mrest.pretrain.render import CorpusRenderer
from mrest.pretrain.scenes import (
    CATEGORIES,
    COLOURS,
    SceneObject,
    SceneView,
    heldout_pairs,
    is_heldout_pair,
)


@pytest.fixture(scope="module")
def renderer():
    r = CorpusRenderer(size=64, copies=4)
    yield r
    r.close()


def _view(azimuth: float = 180.0) -> SceneView:
    return SceneView(lookat=(0.5, 0.0, 0.02), distance=0.55, azimuth=azimuth, elevation=-50,
                     ambient=0.4, diffuse=1.0, table_rgb=(0.6, 0.5, 0.36),
                     floor_rgb=(0.3, 0.3, 0.3))


def test_heldout_pairs_leave_every_colour_and_shape_trainable():
    held = heldout_pairs()
    total = len(COLOURS) * len(CATEGORIES)
    assert 0.1 * total < len(held) < 0.35 * total
    for c in COLOURS:
        assert any(not is_heldout_pair(c, k) for k in CATEGORIES), c
    for k in CATEGORIES:
        assert any(not is_heldout_pair(c, k) for c in COLOURS), k


def test_training_scenes_never_contain_heldout_pairs_and_eval_scenes_always_do(renderer):
    train = render_corpus(renderer, 60, seed=1, heldout=False, grid=8)
    held = render_corpus(renderer, 30, seed=2, heldout=True, grid=8, eval_captions=True)
    for objs, cap in zip(train.objects, train.captions, strict=True):
        assert not any(is_heldout_pair(o.colour, o.category) for o in objs)
        assert cap.count(" a ") + cap.count(" an ") + cap.startswith("a ") >= len(objs) - 1
    for objs, cap in zip(held.objects, held.captions, strict=True):
        first = objs[0]
        assert is_heldout_pair(first.colour, first.category)
        assert vocab.category_word(first.category, False) in cap
    # Every object is visible and its coverage matches the render's resolution.
    for i in range(len(train)):
        k = train.n_objects[i]
        assert (train.coverage[i, :k].sum(-1) > 0).all()
        assert not train.coverage[i, k:].any()
        assert len(train.regions[i]) == k


def test_paraphrases_use_heldout_words_and_negatives_change_only_the_swap(renderer):
    held = render_corpus(renderer, 20, seed=3, heldout=True, grid=8, eval_captions=True)
    train_words = {vocab.colour_word(c, False) for c in COLOURS}
    for i, objs in enumerate(held.objects):
        para = held.extra["paraphrase"][i]
        assert vocab.colour_word(objs[0].colour, True) in para
        assert not set(para.replace(",", "").split()) & train_words
        swap = held.extra["colour_swap"][i]
        if swap is not None:
            assert swap != held.captions[i]
            assert len(swap.split()) == len(held.captions[i].split())
            assert sorted(swap.split()) == sorted(held.captions[i].split())


def test_left_right_words_follow_the_image(renderer):
    from mrest.pretrain.scenes import layout_from_render, relation

    a = SceneObject("block", "red", "medium", "plain", 0.5, 0.12, 0.0)
    b = SceneObject("mug", "blue", "medium", "plain", 0.5, -0.12, 0.0)
    # Looking from +x towards the robot (azimuth 180), +y is on the image's right.
    rgb, seg = renderer.render([a, b], _view(180))
    layout = layout_from_render([a, b], _view(180), seg)
    assert relation(layout, 0, 1) == "right" and relation(layout, 1, 0) == "left"
    red = (rgb[..., 0].astype(int) - rgb[..., 2]) > 80
    assert np.nonzero(red)[1].mean() > 32
    # From the other side the same scene flips.
    _, seg = renderer.render([a, b], _view(0))
    assert relation(layout_from_render([a, b], _view(0), seg), 0, 1) == "left"


def test_segmentation_covers_exactly_the_coloured_pixels(renderer):
    a = SceneObject("block", "red", "large", "plain", 0.5, 0.0, 0.3)
    rgb, seg = renderer.render([a], _view())
    on = seg == 0
    assert on.sum() > 30 and set(np.unique(seg)) == {-1, 0}
    reddish = (rgb[..., 0].astype(int) - rgb[..., 1]) > 60
    assert (reddish & on).sum() / reddish.sum() > 0.95
    cov = patch_coverage(seg, 1, 8)
    assert cov.shape == (1, 64)
    assert cov.sum() * 64 == pytest.approx(on.sum(), rel=1e-5)


def test_unused_pool_objects_are_not_drawn(renderer):
    one = SceneObject("ball", "yellow", "small", "checker", 0.5, 0.0, 0.0)
    renderer.render([SceneObject("shoe", "green", "large", "stripes", 0.45, 0.1, 0.0), one],
                    _view())
    _, seg = renderer.render([one], _view())
    assert set(np.unique(seg)) == {-1, 0}


def _named_pairs(caption: str) -> set[tuple[str, str]]:
    """(colour, category) pairs a training-vocabulary caption names."""
    nouns = {vocab.category_word(k, False): k for k in CATEGORIES}
    pairs, colour = set(), None
    for w in caption.replace(",", "").split():
        if w in COLOURS:
            colour = w
        elif w in nouns and colour is not None:
            pairs.add((colour, nouns[w]))
            colour = None
    return pairs


def test_training_hard_negatives_never_name_heldout_pairs(renderer):
    train = render_corpus(renderer, 60, seed=4, heldout=False, grid=8, negatives=True)
    negs = train.extra["hard_negative"]
    assert sum(n is not None for n in negs) >= 45
    kinds = set()
    for neg, cap, objs in zip(negs, train.captions, train.objects, strict=True):
        if neg is None:
            continue
        assert neg != cap
        assert _named_pairs(cap) == {(o.colour, o.category) for o in objs}
        assert not any(is_heldout_pair(c, k) for c, k in _named_pairs(neg)), neg
        kinds.add("swap" if _named_pairs(neg) != _named_pairs(cap) else "flip")
    assert kinds == {"swap", "flip"}
