"""On-disk layout of the multi-rate store (format version 1) and its low-level helpers.

::

    DATASET/
      zarr.json                      zarr v3 root group
      mrest_dataset.json             THE committed state (replaced atomically on every commit)
      .mrest_writer.lock             flock'ed by the one writer
      streams/<name>/data            (N_total, *shape) samples of every episode, concatenated
      streams/<name>/t_ns            (N_total,) int64 capture times, ns from episode start

Each stream is chunked along time in *blocks* of ``block`` samples (the zarr chunk length), and
every episode starts on a block boundary, so a chunk belongs to exactly one episode and a
committed chunk is never rewritten by a later episode. The metadata document keeps, per episode
and stream, ``start`` / ``length`` and the crc32 of every block of ``t_ns`` and ``data`` (the raw
little-endian sample bytes), so truncation or corruption of any chunk is detected on read. The
zarr arrays' own ``shape`` may run past the committed end (an episode in progress, or one that
was killed); readers only trust the document.
"""

from __future__ import annotations

import contextlib
import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from mrest.streams import StreamSpec

FORMAT_NAME = "mrest-multirate"
FORMAT_VERSION = 1
META_FILE = "mrest_dataset.json"
LOCK_FILE = ".mrest_writer.lock"
STREAMS_GROUP = "streams"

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


def chunk_file(array_dir: Path, block_index: int, ndim: int) -> Path:
    """Path of zarr v3's chunk ``(block_index, 0, ..., 0)`` (default '/' key encoding)."""
    return array_dir.joinpath("c", str(block_index), *(["0"] * (ndim - 1)))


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
