"""Quality measures of a mini build on held-out renders.

* retrieval top-1 (image->text and text->image) among galleries of ``gallery`` scenes, with the
  training vocabulary and with held-out paraphrases/synonyms; chance is 1/gallery;
* binding: does the image prefer its caption over the same caption with the two named objects'
  colours swapped (or with the spatial relation flipped)? chance 0.5;
* localisation of the region term: the patch a region caption scores highest lies on the
  object (covers any of its pixels); chance = the mean fraction of patches the object touches.
"""

from __future__ import annotations

import numpy as np
import torch

from mrest.models.vlm.mini import MiniVLM
from mrest.pretrain.corpus import Corpus


@torch.no_grad()
def embed_images(model: MiniVLM, images: np.ndarray, batch: int = 256
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """(M, S, S, 3) uint8 -> image (M, E) and patch (M, N, E) embeddings."""
    imgs, patches = [], []
    for i in range(0, len(images), batch):
        x = torch.from_numpy(images[i:i + batch]).permute(0, 3, 1, 2).float() / 255
        last = model.tower(x)[-1]
        imgs.append(model.heads.image_embedding(last))
        patches.append(model.heads.patch_embedding(last))
    return torch.cat(imgs), torch.cat(patches)


def retrieval_top1(img: torch.Tensor, txt: torch.Tensor, gallery: int) -> dict[str, float]:
    """Mean top-1 over consecutive galleries of ``gallery`` matching (image, caption) pairs."""
    n = (len(img) // gallery) * gallery
    if n == 0:
        raise ValueError(f"need at least {gallery} evaluation scenes, got {len(img)}")
    i2t = t2i = 0.0
    for s in range(0, n, gallery):
        sim = img[s:s + gallery] @ txt[s:s + gallery].T            # (G, G)
        target = torch.arange(gallery)
        i2t += (sim.argmax(1) == target).float().sum().item()
        t2i += (sim.argmax(0) == target).float().sum().item()
    return {"image_to_text_top1": i2t / n, "text_to_image_top1": t2i / n,
            "chance": 1.0 / gallery, "gallery": gallery, "n": n}


def pairwise_preference(img: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor
                        ) -> dict[str, float]:
    """Fraction of images closer to their caption than to its hard negative."""
    if len(img) == 0:
        return {"accuracy": float("nan"), "chance": 0.5, "n": 0}
    wins = ((img * pos).sum(-1) > (img * neg).sum(-1)).float().mean().item()
    return {"accuracy": wins, "chance": 0.5, "n": len(img)}


def localisation(patches: torch.Tensor, corpus: Corpus, region_txt: list[torch.Tensor]
                 ) -> dict[str, float]:
    """Top-1 patch of each region caption on its object; region_txt[i] is (K_i, E).

    ``caption_agnostic`` is the same model queried with the mean of the scene's region
    captions (one query for every object): what "objectness" alone achieves, the baseline the
    caption must beat. ``chance`` is a uniformly random patch.
    """
    hits = agnostic = 0
    chance, n = 0.0, 0
    for i, txt in enumerate(region_txt):
        k = int(corpus.n_objects[i])
        cov = corpus.coverage[i, :k]                                # (K, N)
        best = (patches[i] @ txt[:k].T).argmax(0).numpy()           # (K,)
        hits += int((cov[np.arange(k), best] > 0).sum())
        mean_query = torch.nn.functional.normalize(txt[:k].mean(0), dim=-1)
        generic = int((patches[i] @ mean_query).argmax())
        agnostic += int((cov[:, generic] > 0).sum())
        chance += float((cov > 0).mean(-1).sum())
        n += k
    return {"accuracy": hits / n, "caption_agnostic": agnostic / n, "chance": chance / n,
            "n": n}


def object_caption_match(patches: torch.Tensor, corpus: Corpus,
                         region_txt: list[torch.Tensor]) -> dict[str, float]:
    """Does each object's pooled patch embedding pick its own caption among the scene's?"""
    hits, chance, n = 0, 0.0, 0
    for i, txt in enumerate(region_txt):
        k = int(corpus.n_objects[i])
        cov = torch.from_numpy(corpus.coverage[i, :k])              # (K, N)
        obj = torch.nn.functional.normalize((cov / cov.sum(-1, keepdim=True)) @ patches[i], dim=-1)
        hits += int(((obj @ txt[:k].T).argmax(1) == torch.arange(k)).sum())
        chance += 1.0
        n += k
    return {"accuracy": hits / n, "chance": chance / n, "n": n}


def evaluate_corpus(model: MiniVLM, corpus: Corpus, text, gallery: int) -> dict[str, dict]:
    """All measures on one evaluation corpus; ``text(list[str]) -> (B, E)`` joint-space text."""
    img, patches = embed_images(model, corpus.images)
    out = {"retrieval": retrieval_top1(img, text(corpus.captions), gallery),
           "retrieval_paraphrase": retrieval_top1(img, text(corpus.extra["paraphrase"]),
                                                  gallery),
           "retrieval_paraphrase_phrasing_only": retrieval_top1(
               img, text(corpus.extra["paraphrase_phrasing"]), gallery)}
    for key in ("colour_swap", "relation_flip"):
        idx = [i for i, c in enumerate(corpus.extra[key]) if c is not None]
        out[f"binding_{key}"] = pairwise_preference(
            img[idx], text([corpus.captions[i] for i in idx]),
            text([corpus.extra[key][i] for i in idx]))
    region_txt = [text(r) for r in corpus.regions]
    out["localisation"] = localisation(patches, corpus, region_txt)
    region_para = [text(r) for r in corpus.extra["region_paraphrase"]]
    out["localisation_paraphrase"] = localisation(patches, corpus, region_para)
    out["object_caption_match"] = object_caption_match(patches, corpus, region_txt)
    out["object_caption_match_paraphrase"] = object_caption_match(patches, corpus, region_para)
    return out
