"""The LeRobot v3.0 dataset layout, as mrest reads and writes it (no ``lerobot`` import).

LeRobot's own package pulls torchvision and, from PyPI, a CUDA build of PyTorch, so mrest
writes and reads the layout itself with ``pyarrow`` (the optional extra ``mrest[lerobot]``) and
the ffmpeg that ``imageio-ffmpeg`` ships::

    ROOT/
      meta/info.json        codebase_version "v3.0", fps (an integer), features (dtype, shape,
                            names; "video" features carry an "info" block), path templates,
                            totals, chunks_size, file size limits, splits
      meta/tasks.parquet    one row per task string: column task_index, the string as the
                            pandas index (what LeRobot's ``pd.read_parquet`` expects)
      meta/episodes/chunk-000/file-000.parquet
                            one row per episode: episode_index, tasks, length,
                            data/{chunk,file}_index, dataset_{from,to}_index,
                            videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp},
                            meta/episodes/{chunk,file}_index, stats/<key>/<stat>
      meta/stats.json       per feature: min, max, mean, std, count (images: per channel, /255)
      data/chunk-XXX/file-YYY.parquet
                            one row per frame: every non-video feature, plus timestamp
                            (frame_index / fps, float32), frame_index, episode_index, index,
                            task_index; many episodes per file
      videos/<key>/chunk-XXX/file-YYY.mp4
                            one MP4 per camera (episodes back to back, constant fps; an episode's
                            frames start at its from_timestamp)

Arrays are stored the way LeRobot's ``get_hf_features_from_features`` declares them: shape
``(1,)`` as a scalar column, ``(n,)`` as a fixed-size list, ``(a, b)`` as nested fixed-size lists
(``datasets.Array2D``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mrest.data.errors import DatasetError

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
MREST_PATH = "meta/mrest.json"
"""mrest's own record in an export (stream specs, windows, episodes): LeRobot ignores it; the
import uses it to rebuild every stream at its native rate."""
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
TIME_TOLERANCE_S = 1e-4
"""LeRobot's default ``tolerance_s``: timestamps and video frame times must match this close."""

DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
NUMERIC_DTYPES = frozenset({"bool", "int8", "int16", "int32", "int64", "uint8", "uint16",
                            "uint32", "uint64", "float16", "float32", "float64"})


def require_pyarrow() -> tuple[Any, Any]:
    """``(pyarrow, pyarrow.parquet)``, or a :class:`DatasetError` that says how to install it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:
        raise DatasetError("LeRobot export/import needs pyarrow: pip install 'mrest[lerobot]' "
                           "(or pip install pyarrow)") from e
    return pa, pq


def chunk_file(n: int) -> tuple[int, int]:
    """The (chunk_index, file_index) of the ``n``-th file of a kind (``CHUNKS_SIZE`` a chunk)."""
    return n // CHUNKS_SIZE, n % CHUNKS_SIZE


def tmp_sibling(out: Path) -> Path:
    """Where an output is written before :func:`publish_dir` moves it to ``out``."""
    return out.parent / f".{out.name}.partial-{os.getpid()}"


def publish_dir(tmp: Path, out: Path) -> None:
    """Move a finished ``tmp`` into place at ``out``: one rename where ``out`` is absent; where
    it is an existing empty directory (perhaps someone's working directory), its entries move
    into it and ``out`` itself stays."""
    if not out.exists():
        os.rename(tmp, out)
        return
    if not out.is_dir() or any(out.iterdir()):
        raise DatasetError("the output appeared while it was being written; nothing was moved "
                           "into it", path=out)
    for child in tmp.iterdir():
        os.rename(child, out / child.name)
    tmp.rmdir()


# ----------------------------------------------------------------------------- arrow columns

def arrow_type(dtype: str, shape: tuple[int, ...] | list[int]) -> Any:
    """The Arrow type LeRobot's HF features give a feature of ``dtype`` and ``shape``."""
    pa, _ = require_pyarrow()
    t = pa.bool_() if dtype == "bool" else pa.from_numpy_dtype(np.dtype(dtype))
    shape = tuple(int(s) for s in shape)
    if shape == (1,):
        return t
    for n in reversed(shape):
        t = pa.list_(t, n)
    return t


def to_arrow(x: np.ndarray, dtype: str, shape: tuple[int, ...]) -> Any:
    """(N, *shape) array -> an Arrow array of :func:`arrow_type` (N rows)."""
    pa, _ = require_pyarrow()
    shape = tuple(int(s) for s in shape)
    x = np.ascontiguousarray(np.asarray(x, dtype=np.dtype(dtype)))
    n = x.shape[0]
    if shape == (1,):
        return pa.array(x.reshape(n))
    arr = pa.array(x.reshape(-1))
    for size in reversed(shape):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr


def from_arrow(col: Any, shape: tuple[int, ...], dtype: str, what: str) -> np.ndarray:
    """An Arrow column of N rows (scalars, fixed-size or plain lists, nested) -> (N, *shape).

    ``what`` names the column in the :class:`DatasetError` raised for nulls or ragged rows."""
    pa, _ = require_pyarrow()
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    n = len(col)
    if col.null_count:
        raise DatasetError(f"{what}: {col.null_count} null rows")
    arr = col
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) \
            or pa.types.is_large_list(arr.type):
        if arr.null_count:
            raise DatasetError(f"{what}: null entries inside a list")
        arr = arr.flatten()
    try:
        values = arr.to_numpy(zero_copy_only=False)
    except (pa.ArrowInvalid, NotImplementedError) as e:
        raise DatasetError(f"{what}: cannot read as numbers ({arr.type}): {e}") from e
    shape = tuple(int(s) for s in shape)
    if values.size != n * int(np.prod(shape)):
        raise DatasetError(f"{what}: {values.size} values for {n} rows of shape {list(shape)} "
                           "(ragged or mis-shaped lists)")
    return values.astype(np.dtype(dtype), copy=False).reshape(n, *shape)


def write_tasks(path: Path, tasks: list[str]) -> None:
    """``meta/tasks.parquet`` as ``pandas.DataFrame({"task_index": ...}, index=tasks)
    .to_parquet`` writes it (the pandas metadata makes the task strings the index)."""
    pa, pq = require_pyarrow()
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.string())}, schema=schema)
    pq.write_table(table, path)


def read_tasks(path: Path) -> dict[int, str]:
    """task_index -> task string of ``meta/tasks.parquet`` (the pandas index column, or a
    ``task`` column)."""
    pa, pq = require_pyarrow()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise DatasetError(f"cannot read {TASKS_PATH}: {e}") from e
    meta = table.schema.metadata or {}
    text_col = None
    if b"pandas" in meta:
        idx = json.loads(meta[b"pandas"]).get("index_columns", [])
        text_col = next((c for c in idx if isinstance(c, str) and c in table.column_names), None)
    if text_col is None:
        text_col = next((c for c in ("task", "__index_level_0__") if c in table.column_names),
                        None)
    if text_col is None or "task_index" not in table.column_names:
        raise DatasetError(f"{TASKS_PATH} has no task strings and task_index column "
                           f"(columns {table.column_names})")
    idx = table.column("task_index").to_pylist()
    text = table.column(text_col).to_pylist()
    return {int(i): str(t) for i, t in zip(idx, text, strict=True)}


# ----------------------------------------------------------------------------------- video

VIDEO_CODECS = {
    # name: (ffmpeg encoder, pixel format, extra ffmpeg options)
    "h264": ("libx264", "yuv420p", ["-crf", "18", "-preset", "medium"]),
    "h264-lossless": ("libx264rgb", "rgb24", ["-qp", "0", "-preset", "medium"]),
}
"""``h264``: what every LeRobot decoder reads (yuv420p, lossy). ``h264-lossless``: H.264 on RGB
at quantiser 0, bit-exact pixels (LeRobot decodes it through the same ffmpeg)."""
GOP = ["-g", "2", "-bf", "0"]
"""A key frame every 2 frames and no B-frames (LeRobot's own default GOP): fast seeking, and
frame k of a file is presented at exactly k / fps."""


class VideoWriter:
    """One MP4 file at a constant ``fps``; frames are (H, W, 3) uint8."""

    def __init__(self, path: Path, fps: int, codec: str, height: int, width: int):
        import imageio_ffmpeg

        encoder, pix_fmt, opts = VIDEO_CODECS[codec]
        if pix_fmt == "yuv420p" and (height % 2 or width % 2):
            raise DatasetError(f"{codec} (yuv420p) needs even image sizes, got {height}x{width}: "
                               "use the lossless codec")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.frames, self.hw = path, 0, (height, width)
        self._gen = imageio_ffmpeg.write_frames(
            str(path), (width, height), pix_fmt_in="rgb24", pix_fmt_out=pix_fmt, fps=fps,
            codec=encoder, quality=None, macro_block_size=1, ffmpeg_log_level="error",
            output_params=[*opts, *GOP])
        self._gen.send(None)

    def write(self, frames: np.ndarray) -> None:
        for f in frames:  # (H, W, 3)
            self._gen.send(np.ascontiguousarray(f, dtype=np.uint8))
        self.frames += len(frames)

    def size_bytes(self) -> int:
        """Bytes ffmpeg has written so far (0 before it created the file)."""
        try:
            return self.path.stat().st_size
        except FileNotFoundError:
            return 0

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None


class VideoCursor:
    """Sequential RGB reader of one video file: ``read(a, b)`` returns frames ``a..b-1``
    (reopening the file when asked to go back)."""

    def __init__(self, path: Path):
        self.path = path
        self._gen: Iterator[bytes] | None = None
        self._pos = 0
        self.size: tuple[int, int] = (0, 0)

    def _open(self) -> None:
        import imageio_ffmpeg

        self.close()
        try:
            gen = imageio_ffmpeg.read_frames(str(self.path), pix_fmt="rgb24")
            meta = next(gen)
        except (OSError, RuntimeError, StopIteration) as e:
            raise DatasetError(f"cannot decode video {str(self.path)!r}: {_last_line(e)}") from e
        self.size = tuple(int(v) for v in meta["size"])  # (W, H)
        self._gen, self._pos = gen, 0

    def read(self, a: int, b: int) -> np.ndarray:
        if self._gen is None or a < self._pos:
            self._open()
        w, h = self.size
        out = np.empty((max(0, b - a), h, w, 3), dtype=np.uint8)
        assert self._gen is not None
        while self._pos < b:
            try:
                buf = next(self._gen)
            except (StopIteration, RuntimeError) as e:
                raise DatasetError(f"video {str(self.path)!r} ends at frame {self._pos}, frames "
                                   f"{a}..{b - 1} were asked for") from e
            if self._pos >= a:
                out[self._pos - a] = np.frombuffer(buf, np.uint8).reshape(h, w, 3)
            self._pos += 1
        return out

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None


def _last_line(text: object) -> str:
    """ffmpeg's multi-line errors as their last line (what went wrong), for a one-line error."""
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    return lines[-1] if lines else "unknown error"


def video_frame_times(path: Path) -> np.ndarray:
    """Presentation time (s) of every frame of a video, as ffmpeg decodes it."""
    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-nostats", "-i", str(path),
           "-map", "0:v:0", "-vf", "showinfo", "-f", "null", "-"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise DatasetError(f"cannot decode video {str(path)!r}: {_last_line(res.stderr)}")
    return np.array([float(m) for m in re.findall(r"pts_time:\s*([-0-9.e]+)", res.stderr)])


def video_info(codec: str, fps: int, height: int, width: int) -> dict[str, Any]:
    """The ``info`` block of a video feature in ``meta/info.json``."""
    return {"video.height": height, "video.width": width, "video.codec": "h264",
            "video.pix_fmt": VIDEO_CODECS[codec][1], "video.is_depth_map": False,
            "video.fps": fps, "video.channels": 3, "has_audio": False}


# ----------------------------------------------------------------------------------- stats

class Stats:
    """Running min / max / mean / std / count of one feature over its valid entries."""

    def __init__(self) -> None:
        self.n: np.ndarray | None = None
        self.s = self.ss = self.lo = self.hi = None
        self.rows = 0

    def add(self, x: np.ndarray, valid: np.ndarray | None = None, axes: tuple = (0,)) -> None:
        """``x`` (N, ...) reduced over ``axes``; ``valid`` broadcasts against ``x``."""
        x = x.astype(np.float64)
        m = np.ones_like(x, dtype=bool) if valid is None else np.broadcast_to(valid, x.shape)
        n = m.sum(axis=axes)
        s = np.where(m, x, 0).sum(axis=axes)
        ss = np.where(m, x * x, 0).sum(axis=axes)
        lo = np.where(m, x, np.inf).min(axis=axes)
        hi = np.where(m, x, -np.inf).max(axis=axes)
        self.rows += int(np.any(m.reshape(m.shape[0], -1), axis=1).sum()) if m.size else 0
        if self.n is None:
            self.n, self.s, self.ss, self.lo, self.hi = n, s, ss, lo, hi
        else:
            self.n, self.s, self.ss = self.n + n, self.s + s, self.ss + ss
            self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)

    def add_images(self, frames: np.ndarray, block: int = 32) -> None:
        """(N, H, W, C) uint8 images: per-channel stats of the pixels scaled to [0, 1]."""
        for a in range(0, frames.shape[0], block):
            x = frames[a:a + block].reshape(-1, frames.shape[-1]).astype(np.float32) / 255.0
            part = Stats()
            part.n = np.full(x.shape[1], x.shape[0], dtype=np.int64)
            part.s, part.ss = x.sum(0, dtype=np.float64), (x * x).sum(0, dtype=np.float64)
            part.lo, part.hi = x.min(0).astype(np.float64), x.max(0).astype(np.float64)
            part.rows = min(block, frames.shape[0] - a)
            self.merge(part)

    def merge(self, other: Stats) -> None:
        self.rows += other.rows
        if other.n is None:
            return
        if self.n is None:
            self.n, self.s, self.ss, self.lo, self.hi = (other.n, other.s, other.ss, other.lo,
                                                         other.hi)
            return
        self.n, self.s, self.ss = self.n + other.n, self.s + other.s, self.ss + other.ss
        self.lo, self.hi = np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi)

    def to_dict(self, keepdims: tuple[int, ...] = ()) -> dict[str, list]:
        """min, max, mean, std (0 where nothing was valid) and count, as nested lists;
        ``keepdims`` reshapes each to that shape (images: ``(3, 1, 1)``)."""
        if self.n is None:
            return {}
        n = np.maximum(self.n, 1)
        mean = self.s / n
        std = np.sqrt(np.maximum(self.ss / n - mean * mean, 0.0))
        have = self.n > 0
        out = {"min": np.where(have, self.lo, 0.0), "max": np.where(have, self.hi, 0.0),
               "mean": np.where(have, mean, 0.0), "std": np.where(have, std, 0.0)}
        if keepdims:
            out = {k: v.reshape(keepdims) for k, v in out.items()}
        res: dict[str, list] = {k: np.asarray(v).tolist() for k, v in out.items()}
        res["count"] = [int(self.rows)]
        return res


def image_hw(ft: dict[str, Any]) -> tuple[int, int]:
    """(height, width) of an image or video feature, shaped (H, W, C) or, where its names say
    so, (C, H, W)."""
    shape = [int(s) for s in ft["shape"]]
    names = ft.get("names") or []
    if len(shape) != 3:
        raise DatasetError(f"image feature shape {shape} is not 3-D")
    if names and str(names[0]).startswith("channel"):
        return shape[1], shape[2]
    return shape[0], shape[1]


# ------------------------------------------------------------------------------ the layout

@dataclass
class Layout:
    """What ``meta/`` of a LeRobot v3 dataset declares (checked on load)."""

    root: Path
    info: dict[str, Any]
    fps: int
    features: dict[str, dict[str, Any]]
    tasks: dict[int, str]
    episodes: list[dict[str, Any]] = field(default_factory=list)
    """One dict per episode (its meta/episodes row, stats columns left out), by episode_index."""

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    def data_file(self, ep: dict[str, Any]) -> Path:
        return self.root / str(self.info["data_path"]).format(
            chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))

    def video_file(self, ep: dict[str, Any], key: str) -> Path:
        return self.root / str(self.info["video_path"]).format(
            video_key=key, chunk_index=int(ep[f"videos/{key}/chunk_index"]),
            file_index=int(ep[f"videos/{key}/file_index"]))

    def video_fps(self, key: str) -> float:
        info = self.features[key].get("info") or {}
        return float(info.get("video.fps", self.fps))


def _err(root: Path, msg: str) -> DatasetError:
    return DatasetError(f"not a usable LeRobot v3 dataset: {msg}", path=root)


def load_layout(root: str | Path) -> Layout:
    """Read and check ``meta/`` of a LeRobot v3 dataset (info, tasks, episodes)."""
    pa, pq = require_pyarrow()
    root = Path(root)
    if not root.is_dir():
        raise DatasetError("no such directory", path=root)
    try:
        info = json.loads((root / INFO_PATH).read_text())
    except FileNotFoundError as e:
        raise _err(root, f"no {INFO_PATH}") from e
    except (OSError, ValueError) as e:
        raise _err(root, f"cannot parse {INFO_PATH}: {e}") from e
    if not isinstance(info, dict):
        raise _err(root, f"{INFO_PATH} is not a JSON object")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise _err(root, f"codebase_version is {version or 'missing'!r}; this reads v3.x "
                   "(convert older datasets with LeRobot's v2.1 -> v3.0 converter)")
    fps = info.get("fps")
    if not isinstance(fps, int | float) or fps <= 0 or float(fps) != int(fps):
        raise _err(root, f"fps must be a positive integer, got {fps!r}")
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        raise _err(root, "info.json declares no features")
    for key, ft in features.items():
        if not isinstance(ft, dict) or "dtype" not in ft or not isinstance(ft.get("shape"), list):
            raise _err(root, f"feature {key!r} needs a dtype and a shape list, got {ft!r}")
    for key in ("data_path",) + (("video_path",) if any(
            f["dtype"] == "video" for f in features.values()) else ()):
        if not isinstance(info.get(key), str):
            raise _err(root, f"info.json has no {key} template")
    if not (root / TASKS_PATH).is_file():
        raise _err(root, f"no {TASKS_PATH}")
    tasks = read_tasks(root / TASKS_PATH)
    files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise _err(root, f"no episode files under {EPISODES_DIR}/")
    rows: list[dict[str, Any]] = []
    for f in files:
        try:
            t = pq.read_table(f)
        except (OSError, pa.ArrowException) as e:
            raise _err(root, f"cannot read {f.relative_to(root)}: {e}") from e
        keep = [c for c in t.column_names if not c.startswith("stats/")]
        rows.extend(t.select(keep).to_pylist())
    need = ["episode_index", "length", "data/chunk_index", "data/file_index",
            "dataset_from_index", "dataset_to_index"]
    for key in [k for k, f in features.items() if f["dtype"] == "video"]:
        need += [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
    for r in rows:
        missing = [c for c in need if r.get(c) is None]
        if missing:
            raise _err(root, f"episode row {r.get('episode_index')!r} lacks {missing}")
    rows.sort(key=lambda r: int(r["episode_index"]))
    if [int(r["episode_index"]) for r in rows] != list(range(len(rows))):
        raise _err(root, "episode_index values are not 0..N-1")
    return Layout(root, info, int(fps), features, tasks, rows)


def episode_rows(lay: Layout, ep: dict[str, Any], cache: dict[Path, Any]) -> Any:
    """The data rows of one episode (an Arrow table ordered by frame_index), checked."""
    pa, pq = require_pyarrow()
    path = lay.data_file(ep)
    e = int(ep["episode_index"])
    if path not in cache:
        cache.clear()  # episodes come in file order: keep one file in memory
        try:
            cache[path] = pq.read_table(path)
        except FileNotFoundError as err:
            raise DatasetError(f"data file {str(path.relative_to(lay.root))!r} is missing",
                               path=lay.root, episode=e) from err
        except (OSError, pa.ArrowException) as err:
            raise DatasetError(f"cannot read {str(path.relative_to(lay.root))!r}: {err}",
                               path=lay.root, episode=e) from err
    table = cache[path]
    for col in ("episode_index", "frame_index"):
        if col not in table.column_names:
            raise DatasetError(f"{path.name} has no {col} column", path=lay.root, episode=e)
    ep_col = table.column("episode_index").to_numpy()
    rows = table.filter(pa.array(ep_col == e))
    frame = rows.column("frame_index").to_numpy()
    order = np.argsort(frame, kind="stable")
    rows = rows.take(pa.array(order))
    length = int(ep["length"])
    if len(rows) != length or not np.array_equal(frame[order], np.arange(length)):
        raise DatasetError(f"{len(rows)} data rows with frame_index "
                           f"{frame[order][:3].tolist()}.. where meta/episodes says length "
                           f"{length}", path=lay.root, episode=e)
    return rows


def validate_lerobot(root: str | Path, decode_videos: bool = True) -> dict[str, Any]:
    """Check a LeRobot v3 dataset against the layout above; return a summary.

    Checks: meta/ (see :func:`load_layout`); every data file holds every non-video feature
    with its declared Arrow type; per episode, rows are frame_index 0..length-1 with
    ``timestamp == frame_index / fps`` (within :data:`TIME_TOLERANCE_S`), global ``index`` from
    dataset_from_index to dataset_to_index, valid task_index; and, with ``decode_videos``, every
    video decodes with ffmpeg, has the declared frame size, frames at exactly ``k / fps``, and
    covers each of its episodes' ``[from_timestamp, from_timestamp + length / fps)``.
    """
    lay = load_layout(root)
    cache: dict[Path, Any] = {}
    frames = 0
    for ep in lay.episodes:
        e = int(ep["episode_index"])
        rows = episode_rows(lay, ep, cache)
        for key, ft in lay.features.items():
            if ft["dtype"] in ("video", "image", "string"):
                continue
            if key not in rows.column_names:
                raise DatasetError(f"data has no column {key!r} declared in info.json",
                                   path=lay.root, episode=e)
            want = arrow_type(ft["dtype"], ft["shape"])
            if rows.schema.field(key).type != want:
                raise DatasetError(f"column {key!r} is {rows.schema.field(key).type}, info.json "
                                   f"declares {want}", path=lay.root, episode=e)
        n = len(rows)
        ts = rows.column("timestamp").to_numpy().astype(np.float64)
        if np.abs(ts - np.arange(n) / lay.fps).max(initial=0) > TIME_TOLERANCE_S:
            raise DatasetError("timestamp is not frame_index / fps", path=lay.root, episode=e)
        idx = rows.column("index").to_numpy()
        if not np.array_equal(idx, np.arange(int(ep["dataset_from_index"]),
                                             int(ep["dataset_to_index"]))):
            raise DatasetError("index does not run from dataset_from_index to dataset_to_index",
                               path=lay.root, episode=e)
        bad = set(rows.column("task_index").to_pylist()) - set(lay.tasks)
        if bad:
            raise DatasetError(f"task_index {sorted(bad)} not in {TASKS_PATH}", path=lay.root,
                               episode=e)
        frames += n
    videos = 0
    if decode_videos:
        by_file: dict[tuple[str, Path], list[dict[str, Any]]] = {}
        for key in lay.video_keys:
            for ep in lay.episodes:
                by_file.setdefault((key, lay.video_file(ep, key)), []).append(ep)
        for (key, path), eps in by_file.items():
            if not path.is_file():
                raise DatasetError(f"video {str(path.relative_to(lay.root))!r} is missing",
                                   path=lay.root, stream=key)
            t = video_frame_times(path)
            fps = lay.video_fps(key)
            if not np.allclose(t, np.arange(t.size) / fps, rtol=0, atol=TIME_TOLERANCE_S):
                raise DatasetError(f"{path.name}: frames are not at k / {fps} s",
                                   path=lay.root, stream=key)
            for ep in eps:
                first = round(float(ep[f"videos/{key}/from_timestamp"]) * fps)
                if first + int(ep["length"]) > t.size:
                    raise DatasetError(f"{path.name} has {t.size} frames, the episode needs "
                                       f"{first}..{first + int(ep['length']) - 1}",
                                       path=lay.root, episode=ep["episode_index"], stream=key)
            cur = VideoCursor(path)
            cur.read(0, 1)
            cur.close()
            h, w = image_hw(lay.features[key])
            if cur.size != (w, h):
                raise DatasetError(f"{path.name} is {cur.size[0]}x{cur.size[1]}, info.json says "
                                   f"{w}x{h}", path=lay.root, stream=key)
            videos += 1
    return {"path": str(lay.root), "codebase_version": lay.info["codebase_version"],
            "fps": lay.fps, "episodes": len(lay.episodes), "frames": frames,
            "tasks": len(lay.tasks), "features": sorted(lay.features), "videos": videos}
