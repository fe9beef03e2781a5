"""Frozen-feature cache: VLM tokens of third-person frames for a fixed set of crop offsets.

The backbone is frozen and the third-person camera only gets geometric augmentation from a
fixed set of crop offsets, so its tokens are a pure function of (frame, offset): they are
computed once and read back during training instead of running the VLM for every sample.

Layout::

    <cache_dir>/vlm-<key>/meta.json                 what the key is made of
    <cache_dir>/vlm-<key>/ep-<content>.safetensors  frames (F,) int64, features (F, K, L, N, D) fp16

``key`` hashes the backbone identity (name, config, weights hash), the crop size and geometry
and the offsets; ``content`` hashes the episode's stored third-person samples (their crc32s
and times, from the dataset document) and the stream spec. Change any of them and the affected
files are rebuilt; appending episodes to a dataset only computes the new ones. Frames stored are
those the slow stage reads (a file is extended when a different stage rate needs others).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from mrest.data.store import Dataset
from mrest.models.policy import MResTPolicy

CACHE_VERSION = 1


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def cache_key(policy: MResTPolicy) -> dict[str, Any]:
    """What the cached features depend on, besides the data."""
    g = policy.tp_geom
    return {"version": CACHE_VERSION, "backbone": policy.backbone.identity(),
            "crop": {"size": g.size, "resized": g.resized, "pad": g.pad},
            "offsets": [list(o) for o in policy.tp_offsets]}


def episode_content_key(ds: Dataset, episode: int, stream: str) -> str:
    """Hash of one episode's stored samples of ``stream`` (crc32 of every chunk and times)."""
    return _sha({"spec": ds.streams[stream].to_dict(), **ds.stored_checksums(episode, stream)})


class FeatureCache:
    """Cached frozen features of selected episodes, held in RAM for training lookups."""

    def __init__(self, directory: Path, offsets: int,
                 frames: dict[int, np.ndarray], features: dict[int, torch.Tensor]):
        self.directory = directory
        self.num_offsets = offsets
        self._frames = frames
        self._features = features
        any_feat = next(iter(features.values()))
        self.feature_shape = tuple(any_feat.shape[2:])  # (L, N, D)
        self._dtype = any_feat.dtype
        self.built: list[int] = []
        """Episodes whose features were (re)computed when the cache was opened."""

    @classmethod
    def open(cls, cache_dir: str | os.PathLike, ds: Dataset, policy: MResTPolicy,
             frames: dict[int, np.ndarray], batch_size: int = 128,
             progress: Callable[[int, int], None] | None = None) -> FeatureCache:
        """Load the features of ``frames`` (episode -> frame indices), computing what's missing."""
        key = cache_key(policy)
        directory = Path(cache_dir) / f"vlm-{_sha(key)}"
        directory.mkdir(parents=True, exist_ok=True)
        meta = directory / "meta.json"
        if not meta.exists():
            _atomic_write_text(meta, json.dumps(key, indent=1))
        stream = policy.tp_stream
        out_frames: dict[int, np.ndarray] = {}
        out_feats: dict[int, torch.Tensor] = {}
        built = []
        total = sum(len(f) for f in frames.values())
        done = 0
        for ep, want in frames.items():
            path = directory / f"ep-{episode_content_key(ds, ep, stream)}.safetensors"
            have_f, have_x = _load(path)
            if have_f is None or not np.isin(want, have_f).all():
                need = want if have_f is None else np.union1d(want, have_f)
                feats = compute_features(ds, ep, stream, need, policy, batch_size)
                tmp = f"{path}.{os.getpid()}.tmp"  # several ranks may write the same file
                save_file({"frames": torch.from_numpy(need.astype(np.int64)),
                           "features": feats}, tmp)
                os.replace(tmp, path)
                have_f, have_x = need.astype(np.int64), feats
                built.append(ep)
            out_frames[ep], out_feats[ep] = have_f, have_x
            done += len(want)
            if progress is not None:
                progress(done, total)
        if not out_feats:
            raise ValueError("feature cache: no episodes given")
        cache = cls(directory, len(policy.tp_offsets), out_frames, out_feats)
        cache.built = built
        return cache

    def lookup(self, frames: Sequence[tuple[int, int]], offsets: torch.Tensor) -> torch.Tensor:
        """[(episode, frame index or -1)] and (B,) offset choices -> (B, L, N, D) float32."""
        if not frames:
            return torch.zeros((0, *self.feature_shape))
        zero = None
        rows = []
        for (ep, f), off in zip(frames, offsets.tolist()[:len(frames)], strict=True):
            if f < 0:  # missing frame: the policy swaps in its learned embedding
                if zero is None:
                    zero = torch.zeros(self.feature_shape, dtype=self._dtype)
                rows.append(zero)
                continue
            have = self._frames[ep]
            j = int(np.searchsorted(have, f))
            if j >= len(have) or have[j] != f:
                raise KeyError(f"feature cache has no frame {f} of episode {ep}")
            rows.append(self._features[ep][j, off])
        # one stacked copy and one conversion for the batch (per-row conversions cost more)
        return torch.stack(rows).float()


@torch.no_grad()
def compute_features(ds: Dataset, episode: int, stream: str, frames: np.ndarray,
                     policy: MResTPolicy, batch_size: int = 128) -> torch.Tensor:
    """(F, K, L, N, D) float16 backbone features of ``frames`` at every fixed offset.

    ``batch_size``: images per backbone call, every offset of a frame in the same call (an
    episode's ~14 slow frames x 5 offsets in one call, not five calls of 14)."""
    offsets = torch.tensor(policy.tp_offsets, dtype=torch.long)  # (K, 2)
    k = len(offsets)
    per_call = max(1, batch_size // k)
    chunks = []
    for a in range(0, len(frames), per_call):
        imgs = torch.from_numpy(np.asarray(ds.read(episode, stream, frames[a:a + per_call])))
        b = imgs.shape[0]
        feats = policy.vlm_features(imgs.repeat(k, 1, 1, 1),               # offset-major
                                    offsets.repeat_interleave(b, dim=0)).half().cpu()
        chunks.append(feats.view(k, b, *feats.shape[1:]).transpose(0, 1))  # (b, K, L, N, D)
    return torch.cat(chunks) if chunks else torch.zeros(0)


def _load(path: Path) -> tuple[np.ndarray | None, torch.Tensor | None]:
    if not path.exists():
        return None, None
    try:
        d = load_file(str(path))
        return d["frames"].numpy(), d["features"]
    except Exception:  # a torn or foreign file: rebuild it
        return None, None


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(f"{path.suffix}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
