"""Contrastive objectives of mini pretraining: image-level InfoNCE and a region-level term.

* Image level (as CLIP, text side locked): symmetric InfoNCE between the pooled image embedding
  and the projected caption embedding over the batch, with NegCLIP-style hard negatives
  (colour-swapped / relation-flipped captions) as extra text columns.
* Region level (for object grounding, in the spirit of MDETR's contrastive alignment):
  (a) *grounding*: each region caption ("the small red block") scores every patch of its own
  image; the target distribution is the object's patch coverage, so the caption must point at
  the patches the object occupies; (b) *object contrast*: the coverage-weighted mean of those
  patch embeddings is matched against every region caption in the batch (InfoNCE, identical
  strings count as positives), which makes each object's embedding carry its own attributes.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def image_text_infonce(img: torch.Tensor, txt: torch.Tensor, scale: torch.Tensor,
                       negatives: torch.Tensor | None = None) -> torch.Tensor:
    """img, txt: (B, E) unit vectors of matching pairs -> symmetric InfoNCE loss.

    ``negatives`` (B', E): extra hard-negative captions, added as columns of the image->text
    direction only (NegCLIP): each image must also beat, e.g., its caption with colours swapped.
    """
    logits = scale * img @ txt.T                                    # (B, B)
    target = torch.arange(img.shape[0], device=img.device)
    t2i = F.cross_entropy(logits.T, target)
    if negatives is not None:
        logits = torch.cat([logits, scale * img @ negatives.T], dim=1)  # (B, B + B')
    return 0.5 * (F.cross_entropy(logits, target) + t2i)


def grounding_loss(patches: torch.Tensor, region_txt: torch.Tensor, coverage: torch.Tensor,
                   image_index: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Soft cross-entropy of region captions over the patches of their own image.

    patches (B, N, E) unit; region_txt (R, E) unit; coverage (R, N) in [0, 1];
    image_index (R,) which image each region caption belongs to.
    """
    logits = scale * torch.einsum("rne,re->rn", patches[image_index], region_txt)  # (R, N)
    target = coverage / coverage.sum(-1, keepdim=True).clamp_min(1e-6)
    return -(target * F.log_softmax(logits, dim=-1)).sum(-1).mean()


def object_embeddings(patches: torch.Tensor, coverage: torch.Tensor,
                      image_index: torch.Tensor) -> torch.Tensor:
    """Coverage-weighted mean patch embedding per object -> (R, E) unit vectors."""
    w = coverage / coverage.sum(-1, keepdim=True).clamp_min(1e-6)   # (R, N)
    return F.normalize(torch.einsum("rn,rne->re", w, patches[image_index]), dim=-1)


def object_text_infonce(obj: torch.Tensor, region_txt: torch.Tensor, region_ids: torch.Tensor,
                        scale: torch.Tensor) -> torch.Tensor:
    """obj, region_txt (R, E); region_ids (R,) caption ids (equal ids are all positives)."""
    logits = scale * obj @ region_txt.T                             # (R, R)
    positive = region_ids[:, None] == region_ids[None, :]          # (R, R)
    log_p = F.log_softmax(logits, dim=-1)
    return -(log_p.masked_fill(~positive, 0).sum(-1) / positive.sum(-1)).mean()
