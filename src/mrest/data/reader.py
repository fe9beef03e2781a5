"""Reading the multi-rate store: validated, checksummed, chunk-cached reads."""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.storage import LocalStore

from mrest.data import layout
from mrest.data.errors import DatasetError
from mrest.data.layout import committed_end, load_document, open_stream_arrays, specs_of

__all__ = ["Dataset", "EpisodeInfo"]


PREFETCH_MAX_BYTES = 256 * 2**20
"""The largest span of one array :meth:`Dataset.prefetch` reads at once."""


@dataclass(frozen=True)
class EpisodeInfo:
    """One committed episode, as the metadata document describes it."""

    index: int
    """Episode index (0-based, in commit order)."""
    instruction: str
    """Language instruction given for the episode."""
    split: str
    """Split name, e.g. ``"train"`` or ``"heldout_colors"``."""
    task: str
    """Task name within the suite."""
    meta: dict = field(default_factory=dict)
    """Free-form JSON metadata (seed, success, ...)."""
    length: dict[str, int] = field(default_factory=dict)
    """stream -> number of samples (0 is allowed; the sampler masks it as missing)."""
    t_end_ns: int = 0
    """End of the episode in ns from its start (>= every capture time)."""

    @property
    def duration_ns(self) -> int:
        return self.t_end_ns


@dataclass(frozen=True)
class _Extent:
    start: int
    length: int
    crc_t: tuple[int, ...]
    crc_data: tuple[int, ...]


class Dataset:
    """Read-only view of the committed episodes of a dataset.

    Reads are by episode-relative sample index; chunks are decoded once, crc-checked and kept
    in an LRU cache of about ``cache_bytes``.
    """

    def __init__(self, path: Path, doc: dict[str, Any], cache_bytes: int):
        self.path = path
        self.format_version: int = doc["format_version"]
        self.suite: dict = doc.get("suite", {})
        self.streams, self._blocks = specs_of(doc, path)
        self.episodes: list[EpisodeInfo] = []
        self._extents: list[dict[str, _Extent]] = []
        for i, ep in enumerate(doc.get("episodes", [])):
            info, ext = self._parse_episode(i, ep)
            self.episodes.append(info)
            self._extents.append(ext)
        self.committed_end = {n: committed_end(doc, n) for n in self.streams}
        self.cache_bytes = cache_bytes
        self._arrays: dict[str, tuple[zarr.Array, zarr.Array]] | None = None
        self._cache: OrderedDict[tuple[str, int, int], np.ndarray] = OrderedDict()
        self._cached_bytes = 0
        self._times: dict[tuple[int, str], np.ndarray] = {}

    @classmethod
    def open(cls, path: str | os.PathLike, validate: bool = True,
             cache_bytes: int = 256 * 2**20) -> Dataset:
        """Open the committed state of a dataset.

        The document, format version and the arrays' structure are always checked.
        ``validate=True`` additionally runs :meth:`validate` (reads every chunk and checks
        crc32 and time order); without it, each chunk is still checked when first read.
        """
        path = Path(path)
        ds = cls(path, load_document(path), cache_bytes)
        ds._open_arrays()
        if validate:
            ds.validate()
        return ds

    def __len__(self) -> int:
        return len(self.episodes)

    def __getstate__(self) -> dict[str, Any]:
        # DataLoader workers get a copy without open handles or cached chunks.
        state = dict(self.__dict__)
        state.update(_arrays=None, _cache=OrderedDict(), _cached_bytes=0, _times={})
        return state

    def stored_checksums(self, episode: int, stream: str) -> dict[str, Any]:
        """``{"length", "crc_t", "crc_data"}`` of one episode's stream: a content fingerprint
        (e.g. for feature caches) that changes whenever a stored sample or time changes."""
        ext = self._extent(episode, stream)
        return {"length": ext.length, "crc_t": list(ext.crc_t), "crc_data": list(ext.crc_data)}

    def episodes_in_split(self, split: str | Sequence[str] | None) -> list[int]:
        """Indices of episodes whose split is ``split`` (or one of them; ``None`` = all)."""
        if split is None:
            return list(range(len(self.episodes)))
        want = {split} if isinstance(split, str) else set(split)
        return [e.index for e in self.episodes if e.split in want]

    # -- reads
    def times(self, episode: int, stream: str) -> np.ndarray:
        """(N,) int64 capture times (ns from episode start) of ``stream`` in ``episode``."""
        key = (episode, stream)
        t = self._times.get(key)
        return self._keep_times(key, self._read_times(episode, stream)) if t is None else t

    def _keep_times(self, key: tuple[int, str], t: np.ndarray) -> np.ndarray:
        """Freeze ``t`` and memoise it: later :meth:`times` calls share the one array."""
        t.setflags(write=False)
        self._times[key] = t
        return t

    def read(self, episode: int, stream: str, index: None | int | slice | np.ndarray = None
             ) -> np.ndarray:
        """Samples of ``stream`` in ``episode`` by episode-relative index.

        ``index``: ``None`` (all, ``(N, *shape)``), a ``slice``, an int (one sample, ``shape``)
        or an int array of any shape (``(*index.shape, *shape)``). Index ``-1`` means *missing*
        (the schedule's ``MISSING``) and yields zeros; the sampler reports it in its mask.
        Python's negative-from-the-end convention is **not** used.
        """
        ext = self._extent(episode, stream)
        spec = self.streams[stream]
        if index is None:
            return self._read_range(episode, stream, 0, ext.length)
        if isinstance(index, slice):
            start, stop, step = index.indices(ext.length)
            if step == 1:
                return self._read_range(episode, stream, start, max(start, stop))
            index = np.arange(start, stop, step)
        scalar = np.ndim(index) == 0
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        bad = (idx < -1) | (idx >= ext.length)
        if bad.any():
            raise DatasetError(f"sample index {int(idx[bad][0])} out of range "
                               f"[-1, {ext.length})", path=self.path, episode=episode,
                               stream=stream)
        out = np.zeros((idx.size, *spec.shape), dtype=spec.dtype)
        block = self._blocks[stream]
        ok = idx >= 0
        if ok.any():
            blk = idx[ok] // block
            for j in np.unique(blk):
                sel = np.flatnonzero(ok)[blk == j]
                out[sel] = self._block_data(episode, stream, int(j))[idx[sel] - j * block]
        if scalar:
            return out[0]
        return out.reshape(*np.shape(index), *spec.shape)

    def validate(self) -> None:
        """Read every chunk of every committed episode and check crc32, time order and bounds.

        Raises :class:`DatasetError` naming the first bad episode and stream.
        """
        for ep in range(len(self.episodes)):
            info = self.episodes[ep]
            for name in self.streams:
                t = self._read_times(ep, name)
                if t.size and int(t[-1]) > info.t_end_ns:
                    raise DatasetError(f"sample at {int(t[-1])} ns after episode end "
                                       f"{info.t_end_ns} ns", path=self.path, episode=ep,
                                       stream=name)
                for j in range(layout.num_blocks(self._extent(ep, name).length,
                                                 self._blocks[name])):
                    self._load_block(ep, name, j)
        self._check_bounds()

    def _check_bounds(self) -> None:
        """The derived ``episode_bounds`` arrays must agree with the document for every
        committed episode they cover (a writer writes a row just before committing its episode,
        so a kill in between leaves a row past the committed count, which is not read here)."""
        root = zarr.open_group(store=LocalStore(self.path, read_only=True), mode="r")
        for name in self.streams:
            sg = root[f"{layout.STREAMS_GROUP}/{name}"]
            if layout.BOUNDS_ARRAY not in sg:
                continue
            have = np.asarray(sg[layout.BOUNDS_ARRAY][:min(sg[layout.BOUNDS_ARRAY].shape[0],
                                                           len(self.episodes))])
            for ep, row in enumerate(have):
                e = self._extents[ep][name]
                if (int(row[0]), int(row[1])) != (e.start, e.start + e.length):
                    raise DatasetError(f"episode_bounds row {row.tolist()} disagrees with the "
                                       f"document [{e.start}, {e.start + e.length})",
                                       path=self.path, episode=ep, stream=name)

    # -- internals
    def _parse_episode(self, i: int, ep: Any) -> tuple[EpisodeInfo, dict[str, _Extent]]:
        def err(msg: str, stream: str | None = None) -> DatasetError:
            return DatasetError(msg, path=self.path, episode=i, stream=stream)

        if not isinstance(ep, dict) or ep.get("index") != i:
            raise err("episode entry is malformed or out of order")
        ext: dict[str, _Extent] = {}
        rec = ep.get("streams", {})
        for name in self.streams:
            s = rec.get(name)
            if s is None:
                raise err("stream missing from the episode", name)
            try:
                e = _Extent(int(s["start"]), int(s["length"]), tuple(map(int, s["crc_t"])),
                            tuple(map(int, s["crc_data"])))
            except (KeyError, TypeError, ValueError) as exc:
                raise err(f"malformed extent {s!r}", name) from exc
            nb = layout.num_blocks(e.length, self._blocks[name])
            if (e.length < 0 or e.start < 0 or e.start % self._blocks[name]
                    or len(e.crc_t) != nb or len(e.crc_data) != nb):
                raise err(f"inconsistent extent (start {e.start}, length {e.length}, "
                          f"{len(e.crc_data)} checksums for {nb} chunks)", name)
            ext[name] = e
        for name in rec:
            if name not in self.streams:
                raise err("episode records a stream the dataset does not declare", name)
        info = EpisodeInfo(index=i, instruction=str(ep.get("instruction", "")),
                           split=str(ep.get("split", "")), task=str(ep.get("task", "")),
                           meta=dict(ep.get("meta", {})),
                           length={n: x.length for n, x in ext.items()},
                           t_end_ns=int(ep.get("t_end_ns", 0)))
        return info, ext

    def _open_arrays(self) -> dict[str, tuple[zarr.Array, zarr.Array]]:
        if self._arrays is None:
            try:
                root = zarr.open_group(store=LocalStore(self.path, read_only=True), mode="r")
            except (FileNotFoundError, ValueError, KeyError) as e:
                raise DatasetError(f"cannot open the zarr root group: {e}", path=self.path) from e
            self._arrays = {
                name: open_stream_arrays(root, self.path, spec, self._blocks[name],
                                          self.committed_end[name])
                for name, spec in self.streams.items()
            }
        return self._arrays

    def _extent(self, episode: int, stream: str) -> _Extent:
        if not 0 <= int(episode) < len(self._extents):
            raise DatasetError(f"no such episode (dataset has {len(self._extents)})",
                               path=self.path, episode=episode, stream=stream)
        ext = self._extents[int(episode)].get(stream)
        if ext is None:
            raise DatasetError(f"no such stream (dataset has {sorted(self.streams)})",
                               path=self.path, episode=episode, stream=stream)
        return ext

    def prefetch(self, streams: Sequence[str], episodes: Sequence[int] | None = None,
                 data: Sequence[str] = ()) -> None:
        """Read the capture times of ``streams`` (and the samples of ``data``) for
        ``episodes`` (None = all) with one store read per array, checked as single reads are;
        later :meth:`times` and :meth:`read` calls for them are answered from memory.

        Setting up a training run reads every episode's times and vector streams, and each
        store read carries a few milliseconds of zarr's own overhead: 600 episodes took 30 s
        read one by one. Samples go into the chunk cache, so only what fits ``cache_bytes``
        stays (vector streams: a few MiB); a span over ``PREFETCH_MAX_BYTES`` is read one
        episode at a time instead."""
        eps = list(range(len(self._extents))) if episodes is None else [int(e) for e in episodes]
        if not eps:
            return
        for stream in dict.fromkeys([*streams, *data]):
            exts = {e: self._extent(e, stream) for e in eps}
            lo = min(x.start for x in exts.values())
            hi = max(x.start + x.length for x in exts.values())
            want_t = [e for e in eps if (e, stream) not in self._times]
            t_all = (self._span_read(want_t[0], stream, "t_ns", lo, hi)
                     if want_t and (hi - lo) * 8 <= PREFETCH_MAX_BYTES else None)
            if t_all is not None:
                for e in want_t:
                    x = exts[e]
                    self._keep_times((e, stream), self._checked_times(
                        e, stream, t_all[x.start - lo:x.start - lo + x.length].copy()))
            if stream in data:
                self._prefetch_data(stream, eps, exts, lo, hi)

    def read_episodes(self, stream: str, episodes: Sequence[int]) -> list[np.ndarray]:
        """Every sample of ``stream`` for each of ``episodes`` (``read(e, stream)`` each), read
        in spans of consecutive episodes of at most :data:`PREFETCH_MAX_BYTES`, one store read
        a span (zarr decodes its chunks concurrently), every block checked. Bypasses the
        chunk cache: for loading a whole stream into RAM (600 episodes of 64 px wrist frames:
        11 s read one by one)."""
        sample = self._sample_bytes(stream)
        exts = {int(e): self._extent(e, stream) for e in episodes}
        out: dict[int, np.ndarray] = {}
        span: list[int] = []

        def flush() -> None:
            if not span:
                return
            lo, last = exts[span[0]].start, exts[span[-1]]
            d = self._span_read(span[0], stream, "data", lo, last.start + last.length)
            for e in span:
                if d is None:
                    out[e] = self.read(e, stream)
                    continue
                x = exts[e]
                arr = d[x.start - lo:x.start - lo + x.length]
                for _ in self._checked_blocks(e, stream, arr):  # raises at a bad block
                    pass
                out[e] = arr.copy()
            span.clear()

        for e in sorted(exts, key=lambda e: exts[e].start):
            if span and (exts[e].start + exts[e].length - exts[span[0]].start) * sample \
                    > PREFETCH_MAX_BYTES:
                flush()
            span.append(e)
        flush()
        return [out[int(e)] for e in episodes]

    def _prefetch_data(self, stream: str, eps: list[int], exts: dict[int, _Extent], lo: int,
                       hi: int) -> None:
        if (hi - lo) * self._sample_bytes(stream) > min(PREFETCH_MAX_BYTES, self.cache_bytes):
            return
        d_all = self._span_read(eps[0], stream, "data", lo, hi)
        if d_all is None:
            return
        for e in eps:
            x = exts[e]
            for j, blk in self._checked_blocks(e, stream, d_all[x.start - lo:x.start - lo
                                                                + x.length]):
                if (stream, e, j) not in self._cache:
                    self._cache_block(stream, e, j, blk.copy())

    def _sample_bytes(self, stream: str) -> int:
        spec = self.streams[stream]
        return max(1, int(np.prod(spec.shape, dtype=np.int64)) * np.dtype(spec.dtype).itemsize)

    def _span_read(self, episode: int, stream: str, which: str, a: int, b: int
                   ) -> np.ndarray | None:
        """One store read over several episodes' samples ``a:b``; None where it fails, and
        the single reads, which name the episode at fault, take over."""
        try:
            return self._zarr_read(episode, stream, which, a, b)
        except DatasetError:
            return None

    def _checked_blocks(self, episode: int, stream: str, arr: np.ndarray
                        ) -> Iterator[tuple[int, np.ndarray]]:
        """(j, block j) of one episode's samples ``arr``, each once it passes its crc32."""
        block = self._blocks[stream]
        for j in range(layout.num_blocks(len(arr), block)):
            yield j, self._checked_block(episode, stream, j, arr[j * block:(j + 1) * block])

    def _read_times(self, episode: int, stream: str) -> np.ndarray:
        ext = self._extent(episode, stream)
        t = self._zarr_read(episode, stream, "t_ns", ext.start, ext.start + ext.length)
        return self._checked_times(episode, stream, t)

    def _checked_times(self, episode: int, stream: str, t: np.ndarray) -> np.ndarray:
        """``t`` (one episode's stored times), once its chunks pass their checksums and it
        is non-negative and monotonic; else a DatasetError naming where."""
        ext = self._extent(episode, stream)
        block = self._blocks[stream]
        for j in range(layout.num_blocks(ext.length, block)):
            if layout.crc32(t[j * block:(j + 1) * block]) != ext.crc_t[j]:
                raise DatasetError(f"t_ns chunk {j} (samples {j * block}..) fails its checksum:"
                                   " the chunk file is corrupted or truncated", path=self.path,
                                   episode=episode, stream=stream)
        if t.size and int(t[0]) < 0:
            raise DatasetError(f"negative capture time {int(t[0])} ns", path=self.path,
                               episode=episode, stream=stream)
        bad = np.flatnonzero(np.diff(t) < 0)
        if bad.size:
            i = int(bad[0])
            raise DatasetError(f"timestamps not monotonic at sample {i + 1} ({int(t[i])} ns then "
                               f"{int(t[i + 1])} ns)", path=self.path, episode=episode,
                               stream=stream)
        return t

    def _zarr_read(self, episode: int, stream: str, which: str, a: int, b: int) -> np.ndarray:
        data_arr, t_arr = self._open_arrays()[stream]
        arr = data_arr if which == "data" else t_arr
        try:
            return np.asarray(arr[a:b])
        except Exception as e:  # a truncated chunk surfaces as a codec error
            first = a - self._extent(episode, stream).start
            raise DatasetError(f"cannot decode {which} of samples {first}..{first + b - a - 1}: "
                               f"{type(e).__name__}: {e} (corrupted or truncated chunk)",
                               path=self.path, episode=episode, stream=stream) from e

    def _load_block(self, episode: int, stream: str, j: int) -> np.ndarray:
        """Decode block ``j`` of an episode's stream and verify its crc32 (no caching)."""
        ext = self._extent(episode, stream)
        block = self._blocks[stream]
        a = ext.start + j * block
        b = ext.start + min((j + 1) * block, ext.length)
        return self._checked_block(episode, stream, j,
                                   self._zarr_read(episode, stream, "data", a, b))

    def _checked_block(self, episode: int, stream: str, j: int, x: np.ndarray) -> np.ndarray:
        """``x`` (block ``j`` of an episode's samples) once it passes its crc32."""
        ext = self._extent(episode, stream)
        block = self._blocks[stream]
        b = ext.start + min((j + 1) * block, ext.length)
        if layout.crc32(x) != ext.crc_data[j]:
            raise DatasetError(f"data chunk {j} (samples {j * block}..{b - ext.start - 1}) fails "
                               "its checksum: the chunk file is corrupted or truncated",
                               path=self.path, episode=episode, stream=stream)
        return x

    def _block_data(self, episode: int, stream: str, j: int) -> np.ndarray:
        key = (stream, int(episode), j)
        x = self._cache.get(key)
        if x is not None:
            self._cache.move_to_end(key)
            return x
        return self._cache_block(stream, episode, j, self._load_block(episode, stream, j))

    def _cache_block(self, stream: str, episode: int, j: int, x: np.ndarray) -> np.ndarray:
        """Keep block ``j`` in the LRU chunk cache (read-only), evicting the oldest ones."""
        x.setflags(write=False)
        self._cache[(stream, int(episode), j)] = x
        self._cached_bytes += x.nbytes
        while self._cached_bytes > self.cache_bytes and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= old.nbytes
        return x

    def _read_range(self, episode: int, stream: str, a: int, b: int) -> np.ndarray:
        spec = self.streams[stream]
        if b <= a:
            return np.zeros((0, *spec.shape), dtype=spec.dtype)
        block = self._blocks[stream]
        parts = []
        for j in range(a // block, (b - 1) // block + 1):
            x = self._block_data(episode, stream, j)
            lo = max(a - j * block, 0)
            hi = min(b - j * block, x.shape[0])
            parts.append(x[lo:hi])
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
