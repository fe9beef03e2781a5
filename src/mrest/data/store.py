"""The crash-safe multi-rate dataset store (zarr v3 + one atomically replaced JSON document).

Every stream is stored at its native rate, never resampled. The committed state of a dataset is
the document ``mrest_dataset.json`` (see :mod:`mrest.data.layout`); an episode is committed by
writing its chunks, fsync'ing them, and then atomically replacing that document. A crash or
``kill -9`` at any point therefore loses at most the episode in progress. Readers trust only the
document and verify a crc32 per chunk, so a truncated or corrupted chunk raises
:class:`DatasetError` naming the episode and stream instead of returning wrong samples.

Writing::

    with DatasetWriter.create(path, streams, suite={"name": "coarse"}) as w:
        with w.episode("pick up the red block", split="train", task="pick") as ep:
            ep.add("wrist_rgb", t_ns, frame)          # one sample
            ep.add_many("force_torque", t_arr, ft)    # many samples
        # clean exit commits; an exception aborts the episode

Reading::

    ds = Dataset.open(path)
    t = ds.times(0, "wrist_rgb")                      # (N,) int64 ns from episode start
    x = ds.read(0, "wrist_rgb", np.array([-1, 0, 5])) # (3, H, W, 3); index -1 -> zeros
"""

from __future__ import annotations

import fcntl
import json
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.storage import LocalStore

from mrest.data import layout
from mrest.data.errors import DatasetError
from mrest.data.layout import FORMAT_VERSION
from mrest.streams import StreamSpec

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetError", "DatasetWriter", "EpisodeInfo",
           "EpisodeRecorder"]


# --------------------------------------------------------------------------- document reading

def _load_document(path: Path) -> dict[str, Any]:
    meta = path / layout.META_FILE
    if not meta.is_file():
        raise DatasetError(f"not an mrest dataset (no {layout.META_FILE})", path=path)
    try:
        doc = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"cannot parse {layout.META_FILE}: {e}", path=path) from e
    if not isinstance(doc, dict) or doc.get("format") != layout.FORMAT_NAME:
        raise DatasetError(f"{layout.META_FILE} is not a {layout.FORMAT_NAME!r} document",
                           path=path)
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(f"unknown format version {version!r} (this mrest reads version "
                           f"{FORMAT_VERSION})", path=path)
    return doc


def _specs_of(doc: dict[str, Any], path: Path) -> tuple[dict[str, StreamSpec], dict[str, int]]:
    specs: dict[str, StreamSpec] = {}
    blocks: dict[str, int] = {}
    for d in doc.get("streams", []):
        try:
            spec = StreamSpec.from_dict(d)
            blocks[spec.name] = int(d["block"])
        except (KeyError, ValueError, TypeError) as e:
            raise DatasetError(f"invalid stream spec in document: {e}", path=path,
                               stream=d.get("name") if isinstance(d, dict) else None) from e
        specs[spec.name] = spec
    if not specs:
        raise DatasetError("document declares no streams", path=path)
    return specs, blocks


def _open_stream_arrays(root: zarr.Group, path: Path, spec: StreamSpec, block: int,
                        committed_end: int) -> tuple[zarr.Array, zarr.Array]:
    """Open and structurally check ``streams/<name>/{data,t_ns}`` against the spec."""
    name = spec.name
    try:
        data = root[f"{layout.STREAMS_GROUP}/{name}/data"]
        t_ns = root[f"{layout.STREAMS_GROUP}/{name}/t_ns"]
    except (KeyError, FileNotFoundError, ValueError) as e:
        raise DatasetError(f"missing stream arrays in the store ({e})", path=path,
                           stream=name) from e
    if not isinstance(data, zarr.Array) or not isinstance(t_ns, zarr.Array):
        raise DatasetError("stream data / t_ns are not zarr arrays", path=path, stream=name)
    if np.dtype(data.dtype) != np.dtype(spec.dtype) or tuple(data.shape[1:]) != spec.shape:
        raise DatasetError(f"stored data is {np.dtype(data.dtype).name}{list(data.shape[1:])}, "
                           f"spec says {spec.dtype}{list(spec.shape)}", path=path, stream=name)
    if np.dtype(t_ns.dtype) != np.int64 or t_ns.ndim != 1:
        raise DatasetError(f"t_ns must be 1-D int64, got {t_ns.dtype}{list(t_ns.shape)}",
                           path=path, stream=name)
    if data.chunks[0] != block or t_ns.chunks[0] != block:
        raise DatasetError(f"chunk length {data.chunks[0]}/{t_ns.chunks[0]} != block {block}",
                           path=path, stream=name)
    for arr, what in ((data, "data"), (t_ns, "t_ns")):
        if arr.shape[0] < committed_end:
            raise DatasetError(f"{what} has {arr.shape[0]} samples but committed episodes "
                               f"need {committed_end} (truncated store)", path=path, stream=name)
    return data, t_ns


def _committed_end(doc: dict[str, Any], name: str) -> int:
    end = 0
    for ep in doc["episodes"]:
        s = ep.get("streams", {}).get(name)
        if s is not None and int(s["length"]) > 0:
            end = max(end, int(s["start"]) + int(s["length"]))
    return end


# --------------------------------------------------------------------------------- writer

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
        self.streams, self._blocks = _specs_of(doc, path)
        self._arrays = {
            name: _open_stream_arrays(root, path, spec, self._blocks[name],
                                      _committed_end(doc, name))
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
                                dtype=spec.dtype, fill_value=0)
                sg.create_array("t_ns", shape=(0,), chunks=(block,), dtype="int64",
                                fill_value=0)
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
        doc = _load_document(path)
        have, _ = _specs_of(doc, path)
        if streams is not None:
            _check_same_streams(have, list(streams), path)
        lock_fd = _lock(path)
        try:
            root = zarr.open_group(store=LocalStore(path), mode="r+")
            w = cls(path, doc, root, lock_fd, durable)
            w._trim_uncommitted()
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
        layout.write_json_atomic(self.path / layout.META_FILE, doc, self.durable)
        self._doc = doc
        self._active = None
        return entry["index"]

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
        for partial in (self.path / layout.STREAMS_GROUP).rglob("*.partial"):
            partial.unlink(missing_ok=True)  # zarr's temp files from a write that was killed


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
            data_arr.resize((b, *data_arr.shape[1:]))
            t_arr.resize((b,))
        data_arr[a:b] = x[:n]
        t_arr[a:b] = t[:n]
        for j in range(0, n, block):
            buf.crc_t.append(layout.crc32(t[j:j + block]))
            buf.crc_data.append(layout.crc32(x[j:j + block]))
        buf.flushed += n
        buf.t, buf.x = ([t[n:]], [x[n:]]) if n < t.size else ([], [])
        buf.pending = t.size - n

    def _fsync_chunks(self) -> None:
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
                        layout.fsync_dir(f.parent)
                layout.fsync_file(adir / "zarr.json")


# --------------------------------------------------------------------------------- reader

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
        self.streams, self._blocks = _specs_of(doc, path)
        self.episodes: list[EpisodeInfo] = []
        self._extents: list[dict[str, _Extent]] = []
        for i, ep in enumerate(doc.get("episodes", [])):
            info, ext = self._parse_episode(i, ep)
            self.episodes.append(info)
            self._extents.append(ext)
        self._committed_end = {n: _committed_end(doc, n) for n in self.streams}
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
        ds = cls(path, _load_document(path), cache_bytes)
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
        if t is None:
            t = self._read_times(episode, stream)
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
                name: _open_stream_arrays(root, self.path, spec, self._blocks[name],
                                          self._committed_end[name])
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

    def _read_times(self, episode: int, stream: str) -> np.ndarray:
        ext = self._extent(episode, stream)
        block = self._blocks[stream]
        t = self._zarr_read(episode, stream, "t_ns", ext.start, ext.start + ext.length)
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
        x = self._zarr_read(episode, stream, "data", a, b)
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
        x = self._load_block(episode, stream, j)
        x.setflags(write=False)
        self._cache[key] = x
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
