"""Writing the multi-rate store: one writer per dataset, atomic episode commit."""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.storage import LocalStore

from mrest.data import layout
from mrest.data.errors import DatasetError
from mrest.data.layout import committed_end, load_document, open_stream_arrays, specs_of
from mrest.streams import StreamSpec

__all__ = ["DatasetWriter", "EpisodeRecorder"]


class DatasetWriter:
    """Appends episodes to a dataset; exactly one writer per dataset (an flock enforces it)."""

    def __init__(self, path: Path, doc: dict[str, Any], root: zarr.Group, lock_fd: int,
                 durable: bool):
        self.path = path
        self._doc = doc
        self._root = root
        self._lock_fd: int | None = lock_fd
        self.durable = durable
        """fsync chunks and the document on commit (survives power loss, not only kill -9)."""
        self.streams, self._blocks = specs_of(doc, path)
        self._arrays = {
            name: open_stream_arrays(root, path, spec, self._blocks[name],
                                      committed_end(doc, name))
            for name, spec in self.streams.items()
        }
        self._active: EpisodeRecorder | None = None

    # -- construction
    @classmethod
    def create(cls, path: str | os.PathLike, streams: Sequence[StreamSpec], suite: dict,
               durable: bool = True) -> DatasetWriter:
        """Create a new, empty dataset at ``path`` (which must not exist or be empty)."""
        path = Path(path)
        streams = list(streams)
        names = [s.name for s in streams]
        if not streams or len(set(names)) != len(names):
            raise DatasetError(f"need at least one stream and unique names, got {names}",
                               path=path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise DatasetError("path exists and is not an empty directory", path=path)
        _check_json(suite, "suite", path)
        path.mkdir(parents=True, exist_ok=True)
        lock_fd = _lock(path)
        try:
            root = zarr.open_group(store=LocalStore(path), mode="a")
            grp = root.create_group(layout.STREAMS_GROUP)
            for spec in streams:
                block = layout.block_length(spec)
                sg = grp.create_group(spec.name, attributes={"mrest_stream": spec.to_dict()})
                sg.create_array("data", shape=(0, *spec.shape), chunks=(block, *spec.shape),
                                dtype=spec.dtype, fill_value=0,
                                chunk_key_encoding=layout.CHUNK_KEY_ENCODING)
                sg.create_array("t_ns", shape=(0,), chunks=(block,), dtype="int64",
                                fill_value=0, chunk_key_encoding=layout.CHUNK_KEY_ENCODING)
                _create_bounds(sg)
            doc = layout.new_document(streams, suite)
            layout.write_json_atomic(path / layout.META_FILE, doc, durable)
            return cls(path, doc, root, lock_fd, durable)
        except BaseException:
            os.close(lock_fd)
            raise

    @classmethod
    def open_append(cls, path: str | os.PathLike, streams: Sequence[StreamSpec] | None = None,
                    durable: bool = True) -> DatasetWriter:
        """Open an existing dataset to append episodes.

        If ``streams`` is given it must equal the dataset's specs (a differing stream is named in
        the error). Chunks left behind by an episode that never committed are removed.
        """
        path = Path(path)
        doc = load_document(path)
        have, _ = specs_of(doc, path)
        if streams is not None:
            _check_same_streams(have, list(streams), path)
        lock_fd = _lock(path)
        try:
            root = zarr.open_group(store=LocalStore(path), mode="r+")
            w = cls(path, doc, root, lock_fd, durable)
            w._trim_uncommitted()
            w._write_bounds(0)  # repairs bounds left behind by a kill right after a commit
            return w
        except BaseException:
            os.close(lock_fd)
            raise

    @classmethod
    def open_or_create(cls, path: str | os.PathLike, streams: Sequence[StreamSpec],
                       suite: dict, durable: bool = True) -> DatasetWriter:
        """Append if a dataset exists at ``path`` (specs must match), else create it."""
        if (Path(path) / layout.META_FILE).is_file():
            return cls.open_append(path, streams, durable)
        return cls.create(path, streams, suite, durable)

    # -- episodes
    @property
    def num_episodes(self) -> int:
        return len(self._doc["episodes"])

    @property
    def suite(self) -> dict:
        return self._doc["suite"]

    def episode(self, instruction: str, split: str, task: str, meta: dict | None = None
                ) -> EpisodeRecorder:
        """Start recording an episode (a context manager: commit on clean exit, abort on error)."""
        if self._lock_fd is None:
            raise DatasetError("writer is closed", path=self.path)
        if self._active is not None:
            raise DatasetError("another episode is still being recorded",
                               path=self.path, episode=self._active.index)
        meta = dict(meta or {})
        _check_json(meta, "episode meta", self.path)
        rec = EpisodeRecorder(self, self.num_episodes, str(instruction), str(split), str(task),
                              meta)
        self._active = rec
        return rec

    def close(self) -> None:
        """Abort any episode in progress and release the writer lock."""
        if self._active is not None:
            self._active.abort()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals used by EpisodeRecorder
    def _block(self, stream: str) -> int:
        return self._blocks[stream]

    def _alloc(self, stream: str) -> int:
        return int(self._doc["alloc"][stream])

    def _commit(self, rec: EpisodeRecorder, entry: dict[str, Any]) -> int:
        doc = dict(self._doc)
        doc["episodes"] = [*self._doc["episodes"], entry]
        doc["alloc"] = {
            name: layout.align_up(entry["streams"][name]["start"]
                                  + entry["streams"][name]["length"], self._blocks[name])
            for name in self.streams
        }
        # Bounds rows go in *before* the document commits the episode: a kill in between
        # leaves only a row past the committed count, which readers ignore; the other order
        # could leave a committed episode whose row is still the zero fill value.
        self._write_bounds(entry["index"], doc)
        layout.write_json_atomic(self.path / layout.META_FILE, doc, self.durable)
        self._doc = doc
        self._active = None
        return entry["index"]

    def _write_bounds(self, first: int, doc: dict[str, Any] | None = None) -> None:
        """Mirror episode rows ``first..`` of ``doc`` (default: the committed document) into
        each ``episode_bounds`` array."""
        doc = self._doc if doc is None else doc
        grp = self._root[layout.STREAMS_GROUP]
        for name in self.streams:
            sg = grp[name]
            arr = sg[layout.BOUNDS_ARRAY] if layout.BOUNDS_ARRAY in sg else _create_bounds(sg)
            rows = layout.episode_bounds(doc, name)
            if arr.shape[0] != rows.shape[0]:
                arr.resize(rows.shape)
            if rows.shape[0] > first:
                arr[first:] = rows[first:]

    def _release(self, rec: EpisodeRecorder) -> None:
        if self._active is rec:
            self._active = None
            self._trim_uncommitted()

    def _trim_uncommitted(self) -> None:
        """Shrink every array to the committed allocation (deletes an aborted episode's chunks)."""
        for name, (data, t_ns) in self._arrays.items():
            keep = self._alloc(name)
            for arr in (data, t_ns):
                if arr.shape[0] > keep:
                    arr.resize((keep, *arr.shape[1:]))
        self._write_bounds(len(self._doc["episodes"]))  # drop a row written before an abort
        for partial in (self.path / layout.STREAMS_GROUP).rglob("*.partial"):
            partial.unlink(missing_ok=True)  # zarr's temp files from a write that was killed


def _create_bounds(stream_group: zarr.Group) -> zarr.Array:
    return stream_group.create_array(layout.BOUNDS_ARRAY, shape=(0, 2), chunks=(4096, 2),
                                     dtype="int64", fill_value=0,
                                     chunk_key_encoding=layout.CHUNK_KEY_ENCODING)


def _lock(path: Path) -> int:
    fd = os.open(path / layout.LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as e:
        os.close(fd)
        raise DatasetError("another process is writing this dataset", path=path) from e
    return fd


def _check_json(obj: object, what: str, path: Path) -> None:
    try:
        json.dumps(obj)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{what} must be JSON-serialisable: {e}", path=path) from e


def _check_same_streams(have: dict[str, StreamSpec], given: list[StreamSpec], path: Path) -> None:
    given_by_name = {s.name: s for s in given}
    for name in sorted(set(have) | set(given_by_name)):
        a, b = have.get(name), given_by_name.get(name)
        if a is None:
            raise DatasetError("stream is not in the existing dataset", path=path, stream=name)
        if b is None:
            raise DatasetError("stream of the existing dataset is missing from the given specs",
                               path=path, stream=name)
        if a != b:
            raise DatasetError(f"stream spec differs from the existing dataset: dataset has "
                               f"{a.to_dict()}, given {b.to_dict()}", path=path, stream=name)


class _StreamBuffer:
    """Samples of one stream not yet flushed to zarr, plus what was already flushed."""

    def __init__(self, start: int):
        self.start = start
        self.flushed = 0
        self.t: list[np.ndarray] = []   # pieces of (n,) int64
        self.x: list[np.ndarray] = []   # pieces of (n, *shape)
        self.pending = 0
        self.last_t: int | None = None
        self.crc_t: list[int] = []
        self.crc_data: list[int] = []


class EpisodeRecorder:
    """Records one episode; samples are checked on ``add`` and flushed in whole chunks."""

    def __init__(self, writer: DatasetWriter, index: int, instruction: str, split: str,
                 task: str, meta: dict):
        self._w = writer
        self.index = index
        """Index the episode will get when it commits."""
        self.instruction, self.split, self.task, self.meta = instruction, split, task, meta
        self._buf = {name: _StreamBuffer(writer._alloc(name)) for name in writer.streams}
        self._open = True

    def _err(self, msg: str, stream: str | None = None) -> DatasetError:
        return DatasetError(msg, path=self._w.path, episode=f"{self.index} (being recorded)",
                            stream=stream)

    def add(self, stream: str, t_ns: int, sample: np.ndarray) -> None:
        """Append one sample captured at ``t_ns`` (ns from episode start)."""
        spec = self._spec(stream)
        x = np.asarray(sample)
        if x.shape != spec.shape:
            raise self._err(f"sample shape {x.shape} != spec shape {spec.shape}", stream)
        self.add_many(stream, np.asarray([t_ns]), x[None])

    def add_many(self, stream: str, t_ns: np.ndarray, data: np.ndarray) -> None:
        """Append ``N`` samples: ``t_ns`` (N,) int, ``data`` (N, *shape)."""
        spec = self._spec(stream)
        t = np.asarray(t_ns)
        x = np.asarray(data)
        if t.ndim != 1 or not (t.dtype.kind in "iu" or t.size == 0):
            raise self._err(f"t_ns must be a 1-D integer array, got {t.dtype}{list(t.shape)}",
                            stream)
        if x.shape != (t.shape[0], *spec.shape):
            raise self._err(f"data shape {x.shape} != (N={t.shape[0]}, *{spec.shape})", stream)
        x = self._cast(x, spec, stream)
        t = t.astype(np.int64)
        self._check_times(stream, t)
        if t.size == 0:
            return
        buf = self._buf[stream]
        buf.t.append(t)
        buf.x.append(x)
        buf.pending += t.size
        buf.last_t = int(t[-1])
        block = self._w._block(stream)
        if buf.pending >= block:
            self._flush(stream, whole_blocks_only=True)

    def commit(self, t_end_ns: int | None = None) -> int:
        """Write the episode durably and return its index.

        ``t_end_ns`` is the episode's end (default: the last capture time over all streams); it
        must not be earlier than any sample.
        """
        self._ensure_open()
        for name in self._buf:
            self._flush(name, whole_blocks_only=False)
        last = max((b.last_t for b in self._buf.values() if b.last_t is not None), default=0)
        t_end = last if t_end_ns is None else int(t_end_ns)
        if t_end < last:
            raise self._err(f"t_end_ns {t_end} is before the last sample at {last} ns")
        if self._w.durable:
            self._fsync_chunks()
        entry = {
            "index": self.index, "instruction": self.instruction, "split": self.split,
            "task": self.task, "meta": self.meta, "t_end_ns": t_end,
            "streams": {name: {"start": b.start, "length": b.flushed, "crc_t": b.crc_t,
                               "crc_data": b.crc_data} for name, b in self._buf.items()},
        }
        idx = self._w._commit(self, entry)
        self._open = False
        return idx

    def abort(self) -> None:
        """Discard the episode (its chunks are removed; nothing committed changes)."""
        if self._open:
            self._open = False
            self._w._release(self)

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None:
            self.abort()
        elif self._open:
            self.commit()

    # -- internals
    def _ensure_open(self) -> None:
        if not self._open:
            raise self._err("episode was already committed or aborted")

    def _spec(self, stream: str) -> StreamSpec:
        self._ensure_open()
        spec = self._w.streams.get(stream)
        if spec is None:
            raise self._err(f"unknown stream (dataset has {sorted(self._w.streams)})", stream)
        return spec

    def _cast(self, x: np.ndarray, spec: StreamSpec, stream: str) -> np.ndarray:
        want = np.dtype(spec.dtype)
        if x.dtype == want:
            return x
        # Float precision changes are routine (MuJoCo gives float64); anything else that could
        # lose information (float -> uint8 image, int64 -> uint8) is a recording bug.
        if np.can_cast(x.dtype, want, "safe") or (x.dtype.kind == "f" and want.kind == "f"):
            return x.astype(want)
        raise self._err(f"dtype {x.dtype.name} does not match spec dtype {want.name}", stream)

    def _check_times(self, stream: str, t: np.ndarray) -> None:
        if t.size == 0:
            return
        last = self._buf[stream].last_t
        if int(t[0]) < 0:
            raise self._err(f"negative capture time {int(t[0])} ns", stream)
        if last is not None and int(t[0]) < last:
            raise self._err(f"timestamps not monotonic ({last} ns then {int(t[0])} ns)", stream)
        bad = np.flatnonzero(np.diff(t) < 0)
        if bad.size:
            i = int(bad[0])
            raise self._err(f"timestamps not monotonic ({int(t[i])} ns then {int(t[i + 1])} ns)",
                            stream)

    def _flush(self, stream: str, whole_blocks_only: bool) -> None:
        buf = self._buf[stream]
        if buf.pending == 0:
            return
        block = self._w._block(stream)
        t = np.concatenate(buf.t)
        x = np.concatenate(buf.x)
        n = (t.size // block) * block if whole_blocks_only else t.size
        if n == 0:
            return
        data_arr, t_arr = self._w._arrays[stream]
        a = buf.start + buf.flushed
        b = a + n
        if t_arr.shape[0] < b:
            # Grow ahead: the document, not the arrays' shape, says what is committed.
            grown = b + layout.GROW_BLOCKS * block
            data_arr.resize((grown, *data_arr.shape[1:]))
            t_arr.resize((grown,))
        data_arr[a:b] = x[:n]
        t_arr[a:b] = t[:n]
        for j in range(0, n, block):
            buf.crc_t.append(layout.crc32(t[j:j + block]))
            buf.crc_data.append(layout.crc32(x[j:j + block]))
        buf.flushed += n
        buf.t, buf.x = ([t[n:]], [x[n:]]) if n < t.size else ([], [])
        buf.pending = t.size - n

    def _fsync_chunks(self) -> None:
        """Make this episode's chunk files (and the directory naming them) durable."""
        for name, b in self._buf.items():
            spec = self._w.streams[name]
            block = self._w._block(name)
            sdir = layout.stream_dir(self._w.path, name)
            first = b.start // block
            for arr_name, ndim in (("data", 1 + len(spec.shape)), ("t_ns", 1)):
                adir = sdir / arr_name
                for j in range(first, first + layout.num_blocks(b.flushed, block)):
                    f = layout.chunk_file(adir, j, ndim)
                    if f.is_file():  # all-zero chunks are not written by zarr (fill value)
                        layout.fsync_file(f)
                layout.fsync_file(adir / "zarr.json")
                layout.fsync_dir(adir)
