"""``mrest data import --format lerobot``: a LeRobot v3.0 dataset into the multi-rate store.

Two readings, chosen by what the dataset carries:

* **An mrest export** (it has ``meta/mrest.json``): every stream is rebuilt at its native rate
  from the per-frame windows and the ``t_ns.<stream>`` / ``sample_index.<stream>`` columns
  (each sample once, at its true capture time), with the original stream specs, suite record
  and per-episode split, task, instruction, meta and end time. Samples the export repeated in
  overlapping windows must agree; a stream that comes back with fewer samples than were
  recorded is an error, except for camera images the export was allowed to drop.
* **Any other LeRobot v3 dataset** (or ``single_rate=True``): its single rate becomes each
  stream's rate. Every numeric feature becomes a stream with one sample per frame (``action``
  -> stream ``action``, kind action; ``observation.state`` -> ``state``, kind proprio;
  ``observation.images.<cam>`` -> ``<cam>``, RGB from the MP4 (or the PNG/JPEG bytes of an
  ``image`` feature); other ``observation.<x>`` -> ``<x>``, kind state). Capture times are
  ``frame_index / fps`` where the ``timestamp`` column agrees within LeRobot's tolerance
  (1e-4 s), else the recorded timestamp. The instruction is LeRobot's task string; splits come
  from ``info.json``'s ``splits`` ranges (default ``train``).

The output must be absent or empty; the store is written beside it and moved into place when
complete, so a failure leaves nothing behind and never touches an existing directory.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from mrest.data.errors import DatasetError
from mrest.data.export import lerobot_format as lf
from mrest.data.export.lerobot import EXPORT_FORMAT, EXPORT_VERSION
from mrest.outputs import OutputPathError
from mrest.schedule import tick_time_ns
from mrest.streams import NS_PER_S, StreamKind, StreamSpec

__all__ = ["import_lerobot"]


class _Videos:
    """One sequential cursor per video file; an episode's frames by its from_timestamp."""

    def __init__(self, lay: lf.Layout):
        self.lay = lay
        self.cursors: dict[Path, lf.VideoCursor] = {}

    def frames(self, ep: dict[str, Any], key: str) -> np.ndarray:
        lay, e = self.lay, int(ep["episode_index"])
        fps = lay.video_fps(key)
        if abs(fps - lay.fps) > 1e-6:
            raise DatasetError(f"video fps {fps:g} differs from the dataset fps {lay.fps}",
                               path=lay.root, episode=e, stream=key)
        path = lay.video_file(ep, key)
        if not path.is_file():
            raise DatasetError(f"video {str(path.relative_to(lay.root))!r} is missing",
                               path=lay.root, episode=e, stream=key)
        cur = self.cursors.get(path)
        if cur is None:
            for c in self.cursors.values():
                c.close()
            self.cursors = {path: (cur := lf.VideoCursor(path))}
        first = round(float(ep[f"videos/{key}/from_timestamp"]) * fps)
        try:
            return cur.read(first, first + int(ep["length"]))
        except DatasetError as err:
            raise DatasetError(str(err), path=lay.root, episode=e, stream=key) from err

    def close(self) -> None:
        for c in self.cursors.values():
            c.close()


def _read_record(lay: lf.Layout) -> dict[str, Any] | None:
    p = lay.root / lf.MREST_PATH
    if not p.is_file():
        return None
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"cannot parse {lf.MREST_PATH}: {e}", path=lay.root) from e
    if not isinstance(rec, dict) or rec.get("format") != EXPORT_FORMAT:
        raise DatasetError(f"{lf.MREST_PATH} is not an {EXPORT_FORMAT!r} record", path=lay.root)
    if rec.get("format_version") != EXPORT_VERSION:
        raise DatasetError(f"{lf.MREST_PATH} has format_version {rec.get('format_version')!r}; "
                           f"this mrest reads {EXPORT_VERSION} (or pass --single-rate)",
                           path=lay.root)
    if len(rec.get("episodes", [])) != len(lay.episodes):
        raise DatasetError(f"{lf.MREST_PATH} records {len(rec.get('episodes', []))} episodes, "
                           f"meta/episodes has {len(lay.episodes)}", path=lay.root)
    return rec


# -------------------------------------------------------------------- rebuilding an export

def _rebuild_stream(s: dict[str, Any], spec: StreamSpec, rows: Any, frames: np.ndarray | None,
                    want: int, where: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns (n,), samples (n, *shape)) of one stream from an export's windows."""
    sample_shape = spec.shape or (1,)
    w = int(s["window"])
    tshape = (1,) if s["video"] or w == 1 else (w,)
    for col in (s["index_column"], s["time_column"]) + (() if s["video"] else (s["feature"],)):
        if col not in rows.column_names:
            raise DatasetError(f"data has no column {col!r}", **where)
    idx = lf.from_arrow(rows.column(s["index_column"]), tshape, "int64",
                        s["index_column"]).reshape(-1)
    t = lf.from_arrow(rows.column(s["time_column"]), tshape, "int64",
                      s["time_column"]).reshape(-1)
    if s["video"]:
        x = frames
    else:
        fshape = sample_shape if w == 1 else (w, *sample_shape)
        x = lf.from_arrow(rows.column(s["feature"]), fshape, spec.dtype, s["feature"])
    x = x.reshape(idx.size, *spec.shape)
    ok = idx >= 0
    uniq, first = np.unique(idx[ok], return_index=True)
    pos = np.flatnonzero(ok)[first]
    if not np.array_equal(uniq, np.arange(want)) and not (
            s["video"] and uniq.size <= want and (uniq.size == 0 or uniq[-1] < want)):
        raise DatasetError(f"the windows hold samples {uniq[:5].tolist()}.. ({uniq.size}) where "
                           f"{want} were recorded", **where)
    times, values = t[pos], x[pos]
    back = np.searchsorted(uniq, idx[ok])  # every window slot -> its unique sample
    if not np.array_equal(t[ok], times[back]):
        raise DatasetError("a sample repeated in two windows has two capture times", **where)
    if not s["video"] and not np.array_equal(x[ok], values[back]):
        raise DatasetError("a sample repeated in two windows has two values", **where)
    return times, values


def _import_export(lay: lf.Layout, rec: dict[str, Any], tmp: Path) -> dict[str, Any]:
    from mrest.data.store import DatasetWriter

    try:
        entries = rec["streams"]
        specs = [StreamSpec.from_dict(s["spec"]) for s in entries]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{lf.MREST_PATH} has a malformed stream entry: {e}",
                           path=lay.root) from e
    counts = {s.name: 0 for s in specs}
    cache: dict[Path, Any] = {}
    videos = _Videos(lay)
    try:
        with DatasetWriter.create(tmp, specs, rec.get("suite") or {}, durable=False) as w:
            for ep, info in zip(lay.episodes, rec["episodes"], strict=True):
                e = int(ep["episode_index"])
                rows = lf.episode_rows(lay, ep, cache)
                with w.episode(info["instruction"], info["split"], info["task"],
                               info.get("meta") or {}) as out:
                    for s, spec in zip(entries, specs, strict=True):
                        where = {"path": lay.root, "episode": e, "stream": spec.name}
                        frames = videos.frames(ep, s["feature"]) if s["video"] else None
                        t, x = _rebuild_stream(s, spec, rows, frames,
                                               int(info["length"][spec.name]), where)
                        out.add_many(spec.name, t, x)
                        counts[spec.name] += t.size
                    out.commit(t_end_ns=int(info["t_end_ns"]))
    finally:
        videos.close()
    return {"mode": "multi-rate", "streams": {
        s.name: {"feature": ent["feature"], "rate_hz": s.rate_hz, "samples": counts[s.name]}
        for s, ent in zip(specs, entries, strict=True)}}


# ------------------------------------------------------------------ any LeRobot v3 dataset

def _stream_name(key: str) -> str:
    for prefix in ("observation.images.", "observation.image.", "observation."):
        if key.startswith(prefix) and len(key) > len(prefix):
            return key[len(prefix):].replace("/", "_")
    return key.replace("/", "_")


def _generic_streams(lay: lf.Layout, skip: set[str]) -> list[tuple[str, StreamSpec]]:
    out: list[tuple[str, StreamSpec]] = []
    names: set[str] = set()
    for key, ft in lay.features.items():
        if key in lf.DEFAULT_FEATURES or key in skip:
            continue
        dtype = str(ft["dtype"])
        if dtype in ("video", "image"):
            h, w = lf.image_hw(ft)
            kind, shape, dtype = StreamKind.RGB, (h, w, 3), "uint8"
        elif dtype in lf.NUMERIC_DTYPES:
            shape = tuple(int(s) for s in ft["shape"])
            kind = (StreamKind.ACTION if key == "action" or key.startswith("action.")
                    else StreamKind.PROPRIO if key == "observation.state" else StreamKind.STATE)
        else:
            continue  # strings and other non-numeric features are not streams
        name = _stream_name(key)
        if name in names:
            name = key.replace(".", "_")
        names.add(name)
        out.append((key, StreamSpec(name, kind, shape, dtype, float(lay.fps))))
    if not out:
        raise DatasetError("no numeric, image or video features to import", path=lay.root)
    return out


def _frame_times(rows: Any, fps: int, where: dict[str, Any]) -> np.ndarray:
    n = len(rows)
    grid = tick_time_ns(np.arange(n), fps)
    if "timestamp" not in rows.column_names:
        return grid
    ts = rows.column("timestamp").to_numpy().astype(np.float64)
    if np.abs(ts - np.arange(n) / fps).max(initial=0) <= lf.TIME_TOLERANCE_S:
        return grid
    t = np.round(ts * NS_PER_S).astype(np.int64)
    if n and (t[0] < 0 or np.any(np.diff(t) < 0)):
        raise DatasetError("timestamps are negative or go backwards", **where)
    return t


def _splits(lay: lf.Layout) -> dict[int, str]:
    out: dict[int, str] = {}
    for name, rng in (lay.info.get("splits") or {}).items():
        try:
            a, b = (int(v) for v in str(rng).split(":"))
        except ValueError:
            continue
        for e in range(a, b):
            out.setdefault(e, str(name))
    return out


def _image_column(col: Any, n: int, hw: tuple[int, int], where: dict[str, Any]) -> np.ndarray:
    import imageio.v3 as iio

    out = np.empty((n, *hw, 3), dtype=np.uint8)
    for i, item in enumerate(col.to_pylist()):
        data = item.get("bytes") if isinstance(item, dict) else None
        if not data:
            raise DatasetError(f"image {i} has no embedded bytes", **where)
        img = np.asarray(iio.imread(data))
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        if img.shape[:2] != hw or img.shape[2] < 3:
            raise DatasetError(f"image {i} is {list(img.shape)}, the feature says "
                               f"{[*hw, 3]}", **where)
        out[i] = img[..., :3]
    return out


def _import_generic(lay: lf.Layout, tmp: Path, skip: set[str]) -> dict[str, Any]:
    from mrest.data.store import DatasetWriter

    streams = _generic_streams(lay, skip)
    specs = [s for _, s in streams]
    suite = {"name": "lerobot", "robot_type": lay.info.get("robot_type"), "fps": lay.fps,
             "codebase_version": lay.info.get("codebase_version"), "source": str(lay.root),
             "features": {s.name: key for key, s in streams}}
    splits = _splits(lay)
    counts = {s.name: 0 for s in specs}
    cache: dict[Path, Any] = {}
    videos = _Videos(lay)
    try:
        with DatasetWriter.create(tmp, specs, suite, durable=False) as w:
            for ep in lay.episodes:
                e = int(ep["episode_index"])
                rows = lf.episode_rows(lay, ep, cache)
                where = {"path": lay.root, "episode": e}
                t = _frame_times(rows, lay.fps, where)
                tasks = ep.get("tasks") or []
                if len(rows) and "task_index" in rows.column_names:
                    ti = int(rows.column("task_index")[0].as_py())
                    instruction = lay.tasks.get(ti, tasks[0] if tasks else "")
                else:
                    instruction = str(tasks[0]) if tasks else ""
                with w.episode(instruction, splits.get(e, "train"), instruction,
                               {"lerobot_episode_index": e}) as out:
                    for key, spec in streams:
                        at = {**where, "stream": spec.name}
                        ftype = lay.features[key]["dtype"]
                        if ftype == "video":
                            x = videos.frames(ep, key)
                        elif key not in rows.column_names:
                            raise DatasetError(f"data has no column {key!r}", **at)
                        elif ftype == "image":
                            x = _image_column(rows.column(key), len(rows), spec.shape[:2], at)
                        else:
                            x = lf.from_arrow(rows.column(key), spec.shape, spec.dtype, key)
                        if ftype == "video" and x.shape[1:3] != spec.shape[:2]:
                            raise DatasetError(f"video frames are {x.shape[2]}x{x.shape[1]}, "
                                               f"info.json says {spec.shape[1]}x"
                                               f"{spec.shape[0]}", **at)
                        out.add_many(spec.name, t, x)
                        counts[spec.name] += t.size
                    out.commit(t_end_ns=int(t[-1]) if t.size else 0)
    finally:
        videos.close()
    return {"mode": "single-rate", "streams": {
        s.name: {"feature": key, "rate_hz": s.rate_hz, "samples": counts[s.name]}
        for key, s in streams}}


def import_lerobot(src: str | os.PathLike, out: str | os.PathLike,
                   single_rate: bool = False) -> dict[str, Any]:
    """Import the LeRobot v3 dataset ``src`` into a new multi-rate store at ``out``.

    ``single_rate``: read an mrest export like any LeRobot dataset (one rate; its ``t_ns.*``
    and ``sample_index.*`` columns left out). Returns a summary; raises :class:`DatasetError`
    for bad input (the module docstring says what is read how).
    """
    lf.require_pyarrow()
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputPathError(f"OUT {str(out)!r} exists and is not an empty directory; pass a "
                              "new path")
    if not out.parent.is_dir():
        raise OutputPathError(f"OUT {str(out)!r}: the directory {str(out.parent)!r} does not "
                              "exist; create it first")
    lay = lf.load_layout(src)
    rec = _read_record(lay)
    tmp = lf.tmp_sibling(out.resolve())
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        if rec is not None and not single_rate:
            summary = _import_export(lay, rec, tmp)
        else:
            skip = set()
            if rec is not None:
                skip = {c for s in rec.get("streams", [])
                        for c in (s.get("time_column"), s.get("index_column"))}
            summary = _import_generic(lay, tmp, skip)
        lf.publish_dir(tmp, out.resolve())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": str(out), "source": str(lay.root), "fps": lay.fps,
            "episodes": len(lay.episodes), **summary}
