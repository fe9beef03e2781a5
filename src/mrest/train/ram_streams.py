"""A stream of many episodes held in RAM as one array, so a batch reads it in one indexing step.

Batches mix control ticks of many episodes (16-60 of them in a batch of 64); reading a stream
episode by episode costs a handful of numpy calls per episode, which adds up to milliseconds a
step. Here every episode's samples sit back to back in ``data`` and a batch's (episode, sample)
pairs become one flat index.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class RamStream:
    """Samples of one stream for the given episodes: ``data`` (N_total, *shape)."""

    def __init__(self, episodes: Sequence[int], parts: Sequence[np.ndarray]):
        if len(episodes) != len(parts) or not parts:
            raise ValueError("need one array of samples per episode, and at least one")
        self.data = np.concatenate(parts)
        starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])[:-1]])
        self.start = np.full(max(episodes) + 1, -1, dtype=np.int64)
        """episode -> row of its first sample in ``data`` (-1 = not held)."""
        self.start[np.asarray(episodes)] = starts
        self.length = {int(e): len(p) for e, p in zip(episodes, parts, strict=True)}

    def episode(self, e: int) -> np.ndarray:
        """(N_e, *shape) view of one episode's samples."""
        a = int(self.start[e])
        return self.data[a:a + self.length[int(e)]]

    def take(self, episodes: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(B,) episodes, (B, W) episode-relative sample indices (-1 = missing -> zeros)
        -> (B, W, *shape)."""
        missing = idx < 0
        if missing.all():
            return np.zeros((*idx.shape, *self.data.shape[1:]), dtype=self.data.dtype)
        rows = np.where(missing, 0, self.start[episodes][:, None] + idx)
        out = self.data[rows]
        out[missing] = 0
        return out
