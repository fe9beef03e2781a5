"""Static scenes for the keypoint tokens: many more scenes than demonstrations, no expert.

The keypoint tokens (``mrest.models.keypoint``) learn where the named object and its goal are
from the third-person image; with a few hundred demonstrations they see a few hundred scenes,
and more scenes were what made them better (150 -> 450 halved the object error). A scene costs
an expert rollout in a demonstration, but only a reset and one frame here: the suite draws a
fresh episode (objects, distractors, instruction) on the dataset's split and appearance, the
first third-person frame is kept, and the labels come from the episode's metadata exactly as
for demonstrations (:func:`mrest.train.keypoint_labels.episode_keypoints`). Training only; the
frozen VLM's features of each scene (one random crop of the fixed set) are computed once and
held in RAM, and every training step adds the keypoint loss of a random batch of them. With a
finetuned VLM (``vlm.finetune``) the scenes' images are held instead and encoded at each step
by the VLM as it is then, like the demonstrations' frames (the feature cache is off too).

Scene seeds lie at or above 2**33, apart from collection seeds (32-bit) and evaluation seeds
([2**32, 2**33)), so no scene is an evaluation episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mrest.data.store import Dataset
from mrest.policy_api import StageInputs
from mrest.train.keypoint_labels import episode_keypoints

SCENE_SEED_BASE = 1 << 33


@dataclass
class KeypointScenes:
    """Static scenes with their keypoint labels: cached frozen VLM features, or (with a
    finetuned VLM, whose features change as it trains) the images themselves."""

    features: torch.Tensor | None
    """(M, L, N, D) float16 frozen VLM features (one crop per scene); None with ``images``."""
    instructions: list[str]
    """(M,) instruction of each scene."""
    xy: torch.Tensor
    """(M, K, 2) world (x, y) labels (metres)."""
    valid: torch.Tensor
    """(M, K) bool."""
    images: torch.Tensor | None = None
    """(M, H, W, 3) uint8 first third-person frames, for a finetuned VLM to encode live
    (its crop drawn by the slow stage's augmentation); None with ``features``."""
    stream: str = ""
    """The third-person stream the images are samples of."""
    prior: torch.Tensor | None = None
    """(M, N) the frozen VLM's grounding logits of each scene for its instruction, computed
    once with ``features`` (they never change while the VLM is frozen; ~3 ms a step of 32
    scenes on one core); None where the policy has no prior, or with ``images``."""

    def __len__(self) -> int:
        return len(self.instructions)

    def batch(self, n: int, generator: torch.Generator, rows: tuple[int, int] | None = None
              ) -> SceneBatch:
        """``n`` random scenes; ``rows`` (start, stop) keeps that slice of them (a rank's
        share of the step's scenes: every rank draws the same ``n``)."""
        idx = torch.randint(0, len(self), (n,), generator=generator)
        if rows is not None:
            idx = idx[rows[0]:rows[1]]
        return SceneBatch(None if self.features is None else self.features[idx].float(),
                          [self.instructions[i] for i in idx], self.xy[idx], self.valid[idx],
                          None if self.images is None else self.images[idx], self.stream,
                          None if self.prior is None else self.prior[idx])


@dataclass
class SceneBatch:
    """A batch of static scenes for the auxiliary keypoint loss."""

    features: torch.Tensor | None
    """(B, L, N, D) float32; None: the slow stage encodes ``images``."""
    instructions: list[str]
    xy: torch.Tensor
    """(B, K, 2)."""
    valid: torch.Tensor
    """(B, K)."""
    images: torch.Tensor | None = None
    """(B, H, W, 3) uint8 (a finetuned VLM encodes them live)."""
    stream: str = ""
    """The third-person stream of ``images``."""
    prior: torch.Tensor | None = None
    """(B, N) frozen grounding logits (with ``features``; None: computed in the forward)."""

    def slow_inputs(self) -> StageInputs:
        streams = {} if self.images is None else {self.stream: self.images[:, None]}
        return StageInputs(streams=streams, instruction=list(self.instructions))


def render_scenes(ds: Dataset, count: int, tp_stream: str, seed: int = 0
                  ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
    """``count`` fresh scenes of the dataset's suite, split and appearance ->
    (M, H, W, 3) uint8 first third-person frames, instructions, (M, K, 2) labels, (M, K)."""
    from mrest.envs.suites import make_env_from_record

    suite = ds.suite["name"]
    splits = sorted({e.split for e in ds.episodes})
    env = make_env_from_record(suite, ds.suite.get("task_config"), split=splits[0])
    want = tuple(ds.streams[tp_stream].shape)
    images, texts, xy, valid = [], [], [], []
    try:
        for i in range(count):
            obs, _ = env.reset(seed=SCENE_SEED_BASE + seed * 1_000_003 + i,
                               options={"split": splits[i % len(splits)]})
            entry = obs[tp_stream]
            n = int(entry["n"])
            if n == 0:
                raise ValueError(f"suite {suite!r} gives no {tp_stream!r} frame at reset")
            frame = np.asarray(entry["data"][n - 1])
            if frame.shape != want:
                raise ValueError(f"scene frames are {frame.shape}, the dataset's {tp_stream!r} "
                                 f"is {want}: the suite config differs from the recording")
            kp = episode_keypoints({**env.episode_meta(), "target_moved_ns": None})
            images.append(frame)
            texts.append(str(env.instruction))
            xy.append(kp.xy)
            valid.append(kp.valid_until_ns > 0)
    finally:
        env.close()
    return np.stack(images), texts, np.stack(xy), np.stack(valid)


def build_keypoint_scenes(policy, ds: Dataset, count: int, seed: int = 0,
                          batch: int = 64) -> KeypointScenes:
    """Render ``count`` scenes and cache their frozen features (see the module docstring);
    with a finetuned VLM keep the images instead (cached features would go stale)."""
    images, texts, xy, valid = render_scenes(ds, count, policy.tp_stream, seed)
    k = policy.n_keypoints
    xy_t, valid_t = torch.from_numpy(xy[:, :k]), torch.from_numpy(valid[:, :k])
    if policy.finetune_vlm:
        return KeypointScenes(None, texts, xy_t, valid_t, torch.from_numpy(images),
                              policy.tp_stream)
    g = torch.Generator().manual_seed(seed)
    feats, priors = [], []
    for i in range(0, len(images), batch):
        chunk = torch.from_numpy(images[i:i + batch])
        pick = torch.randint(0, len(policy.tp_offsets), (len(chunk),), generator=g)
        offsets = torch.tensor(policy.tp_offsets, dtype=torch.long)[pick]
        with torch.no_grad():
            half = policy.vlm_features(chunk, offsets).half().cpu()
        feats.append(half)
        # from the stored float16 features, as the training step would compute them
        priors.append(policy.grounding_logits(half, texts[i:i + batch]))
    prior = None if any(p is None for p in priors) else torch.cat(priors).cpu()
    return KeypointScenes(torch.cat(feats), texts, xy_t, valid_t, stream=policy.tp_stream,
                          prior=prior)
