"""Render a caption corpus: images, captions, region captions and per-patch object coverage."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mrest.pretrain.render import CorpusRenderer, SceneObject
from mrest.pretrain.scenes import (
    SceneRanges,
    layout_from_render,
    region_caption,
    sample_scene,
    scene_caption,
)


@dataclass
class Corpus:
    """M rendered scenes with captions. K = most objects per scene, N = patches per image."""

    images: np.ndarray
    """(M, S, S, 3) uint8."""
    coverage: np.ndarray
    """(M, K, N) float32: fraction of each patch covered by each object (0 for padding)."""
    n_objects: np.ndarray
    """(M,) int64 objects per scene."""
    captions: list[str]
    """M image captions in the training vocabulary."""
    regions: list[list[str]]
    """Per scene, one region caption per object ("the small red block")."""
    objects: list[list[SceneObject]]
    """The scene contents (for evaluation captions and reports)."""
    extra: dict[str, list] = field(default_factory=dict)
    """Evaluation captions: paraphrases, colour-swapped and relation-flipped negatives."""

    def __len__(self) -> int:
        return len(self.captions)


def patch_coverage(seg: np.ndarray, n_objects: int, grid: int) -> np.ndarray:
    """(S, S) object index map -> (n_objects, grid*grid) covered fraction of each patch."""
    s = seg.shape[0]
    p = s // grid
    onehot = seg[None] == np.arange(n_objects)[:, None, None]       # (K, S, S)
    cells = onehot.reshape(n_objects, grid, p, grid, p).mean(axis=(2, 4))
    return cells.reshape(n_objects, grid * grid).astype(np.float32)


def hard_negative(objs: list[SceneObject], layout, caption, prefer_swap: bool) -> str | None:
    """A training caption's hard negative (NegCLIP-style): the two named objects' colours
    swapped or the relation flipped (``prefer_swap`` picks when both apply); never one that
    names a held-out colour x shape pair."""
    from mrest.pretrain.scenes import is_heldout_pair, relation

    a, b = objs[0], objs[1]
    can_swap = a.colour != b.colour and a.category != b.category and not (
        is_heldout_pair(b.colour, a.category) or is_heldout_pair(a.colour, b.category))
    can_flip = relation(layout, 0, 1) != "near"
    if can_swap and (prefer_swap or not can_flip):
        return caption(colour_swap=True)
    return caption(relation_flip=True) if can_flip else None


def render_corpus(renderer: CorpusRenderer, n: int, seed: int, heldout: bool, grid: int,
                  ranges: SceneRanges | None = None, eval_captions: bool = False,
                  progress: str | None = None, negatives: bool = False) -> Corpus:
    """Render ``n`` scenes (``heldout``: each contains a held-out colour x shape pair).

    ``eval_captions`` adds the evaluation captions; ``negatives`` a hard negative per scene.
    """
    ranges = ranges or SceneRanges()
    rng = np.random.default_rng(seed)
    size = renderer.size
    k_max = ranges.max_objects
    images = np.zeros((n, size, size, 3), np.uint8)
    coverage = np.zeros((n, k_max, grid * grid), np.float32)
    n_obj = np.zeros(n, np.int64)
    captions: list[str] = []
    regions: list[list[str]] = []
    objects: list[list[SceneObject]] = []
    extra: dict[str, list] = {"paraphrase": [], "paraphrase_phrasing": [], "colour_swap": [],
                              "relation_flip": [], "region_paraphrase": [], "relation": [],
                              "hard_negative": []}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, desc=progress, unit="scene")
    i = 0
    while i < n:
        objs, view = sample_scene(rng, ranges, heldout)
        rgb, seg = renderer.render(objs, view)
        counts = np.bincount(seg[seg >= 0].astype(np.int64), minlength=len(objs))
        if counts.min() < ranges.min_pixels:
            continue  # an object is hidden or too small to be named honestly
        layout = layout_from_render(objs, view, seg)
        images[i] = rgb
        coverage[i, :len(objs)] = patch_coverage(seg, len(objs), grid)
        n_obj[i] = len(objs)
        # Negatives reuse the positive's template and words, so only the swap differs.
        cap_seed = int(rng.integers(2**31))

        def caption(objs=objs, layout=layout, cap_seed=cap_seed, **kw) -> str:
            return scene_caption(objs, layout, np.random.default_rng(cap_seed), **kw)

        captions.append(caption())
        regions.append([region_caption(o) for o in objs])
        objects.append(objs)
        if negatives:
            extra["hard_negative"].append(
                hard_negative(objs, layout, caption, prefer_swap=cap_seed % 2 == 0))
        if eval_captions:
            from mrest.pretrain.scenes import relation

            extra["paraphrase"].append(caption(paraphrase=True))
            extra["paraphrase_phrasing"].append(caption(heldout_phrasing=True))
            same_colour = objs[0].colour == objs[1].colour
            extra["colour_swap"].append(
                None if same_colour else caption(colour_swap=True))
            rel = relation(layout, 0, 1)
            extra["relation"].append(rel)
            extra["relation_flip"].append(
                None if rel == "near" else caption(relation_flip=True))
            extra["region_paraphrase"].append([region_caption(o, True) for o in objs])
        i += 1
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return Corpus(images, coverage, n_obj, captions, regions, objects,
                  {k: v for k, v in extra.items() if v})
