"""On-disk layout of the multi-rate store (format version 1) and its low-level helpers.

::

    DATASET/
      zarr.json                      zarr v3 root group
      mrest_dataset.json             THE committed state (replaced atomically on every commit)
      .mrest_writer.lock             flock'ed by the one writer
      streams/<name>/data            (N_total, *shape) samples of every episode, concatenated
      streams/<name>/t_ns            (N_total,) int64 capture times, ns from episode start
      streams/<name>/episode_bounds  (E, 2) int64 [start, stop) rows of each episode, for plain
                                     zarr readers; derived from the document after each commit
                                     (chunk files flat: data/c.<block>.0.0.0, t_ns/c.<block>)

Each stream is chunked along time in *blocks* of ``block`` samples (the zarr chunk length), and
every episode starts on a block boundary, so a chunk belongs to exactly one episode and a
committed chunk is never rewritten by a later episode. The metadata document keeps, per episode
and stream, ``start`` / ``length`` and the crc32 of every block of ``t_ns`` and ``data`` (the raw
little-endian sample bytes), so truncation or corruption of any chunk is detected on read. The
zarr arrays' own ``shape`` may run past the committed end (an episode in progress, or one that
was killed); readers only trust the document.

Why zarr's own metadata cannot break committed episodes: arrays only grow while recording and
shrink back only to the committed allocation, and zarr >= 3.1.3's ``LocalStore`` writes every
file, ``zarr.json`` included, to a temporary file and renames it into place (zarr-python PR
#3412), so a kill leaves the old or the new ``zarr.json``, both covering every committed sample.
"""

from __future__ import annotations

import contextlib
import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from mrest.data.errors import DatasetError
from mrest.streams import StreamSpec

FORMAT_NAME = "mrest-multirate"
FORMAT_VERSION = 1
META_FILE = "mrest_dataset.json"
LOCK_FILE = ".mrest_writer.lock"
STREAMS_GROUP = "streams"
BOUNDS_ARRAY = "episode_bounds"

BLOCK_TARGET_BYTES = 512 * 1024
"""Aim for chunks of about this many raw bytes (big enough for zstd, small enough to cache)."""
MAX_BLOCK = 1024
"""Cap on samples per chunk, so short episodes of fast streams do not waste index space."""


def block_length(spec: StreamSpec) -> int:
    """Samples per chunk for a stream: a power of two near ``BLOCK_TARGET_BYTES`` raw bytes."""
    sample_bytes = max(1, int(np.prod(spec.shape, dtype=np.int64)) * np.dtype(spec.dtype).itemsize)
    n = max(1, BLOCK_TARGET_BYTES // sample_bytes)
    return int(min(MAX_BLOCK, 1 << (int(n).bit_length() - 1)))


def num_blocks(length: int, block: int) -> int:
    return -(-int(length) // int(block))


def align_up(n: int, block: int) -> int:
    return num_blocks(n, block) * int(block)


def crc32(a: np.ndarray) -> int:
    """crc32 of the raw little-endian bytes of ``a`` (C order)."""
    a = np.ascontiguousarray(a)
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and not _little_endian()):
        a = a.astype(a.dtype.newbyteorder("<"))
    return zlib.crc32(a.view(np.uint8).reshape(-1)) & 0xFFFFFFFF


def _little_endian() -> bool:
    return np.little_endian


def stream_dir(root: Path, stream: str) -> Path:
    return root / STREAMS_GROUP / stream


CHUNK_KEY_ENCODING = {"name": "default", "separator": "."}
"""Flat chunk files (``c.7.0.0.0``): a commit fsyncs one directory per array, not one per chunk."""

GROW_BLOCKS = 64
"""Arrays grow by this many chunks at a time (each resize rewrites zarr.json)."""


def chunk_file(array_dir: Path, block_index: int, ndim: int) -> Path:
    """Path of the chunk ``(block_index, 0, ..., 0)`` under :data:`CHUNK_KEY_ENCODING`."""
    return array_dir / ".".join(["c", str(block_index), *(["0"] * (ndim - 1))])


def fsync_file(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(p: Path) -> None:
    # Some filesystems refuse fsync on directories; the data itself is still written.
    with contextlib.suppress(OSError):
        fsync_file(p)


def write_json_atomic(path: Path, doc: dict[str, Any], durable: bool = True) -> None:
    """Replace ``path`` by ``doc`` so that a crash leaves either the old or the new document."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    data = json.dumps(doc, indent=1, sort_keys=False).encode()
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        if durable:
            os.fsync(f.fileno())
    os.replace(tmp, path)
    if durable:
        fsync_dir(path.parent)


def new_document(streams: list[StreamSpec], suite: dict[str, Any]) -> dict[str, Any]:
    from mrest import __version__

    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "written_by": f"mrest {__version__}",
        "streams": [{**s.to_dict(), "block": block_length(s)} for s in streams],
        "suite": suite,
        "alloc": {s.name: 0 for s in streams},
        "episodes": [],
    }


# ------------------------------------------------------------ reading the committed state

def load_document(path: Path) -> dict[str, Any]:
    meta = path / META_FILE
    if not meta.is_file():
        raise DatasetError(f"not an mrest dataset (no {META_FILE})", path=path)
    try:
        doc = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"cannot parse {META_FILE}: {e}", path=path) from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise DatasetError(f"{META_FILE} is not a {FORMAT_NAME!r} document",
                           path=path)
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(f"unknown format version {version!r} (this mrest reads version "
                           f"{FORMAT_VERSION})", path=path)
    return doc


def specs_of(doc: dict[str, Any], path: Path) -> tuple[dict[str, StreamSpec], dict[str, int]]:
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


def open_stream_arrays(root: zarr.Group, path: Path, spec: StreamSpec, block: int,
                        committed_end: int) -> tuple[zarr.Array, zarr.Array]:
    """Open and structurally check ``streams/<name>/{data,t_ns}`` against the spec."""
    name = spec.name
    try:
        data = root[f"{STREAMS_GROUP}/{name}/data"]
        t_ns = root[f"{STREAMS_GROUP}/{name}/t_ns"]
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


def committed_end(doc: dict[str, Any], name: str) -> int:
    end = 0
    for ep in doc["episodes"]:
        s = ep.get("streams", {}).get(name)
        if s is not None and int(s["length"]) > 0:
            end = max(end, int(s["start"]) + int(s["length"]))
    return end


def episode_bounds(doc: dict[str, Any], name: str) -> np.ndarray:
    """(E, 2) int64 ``[start, stop)`` store rows of stream ``name`` in every committed episode."""
    rows = [(int(e["streams"][name]["start"]),
             int(e["streams"][name]["start"]) + int(e["streams"][name]["length"]))
            for e in doc["episodes"]]
    return np.asarray(rows, dtype=np.int64).reshape(-1, 2)
