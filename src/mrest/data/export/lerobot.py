"""``mrest data export --format lerobot``: a multi-rate dataset as a LeRobot v3.0 dataset.

LeRobot records one row per frame at one fixed ``fps``; the multi-rate store keeps every sensor
at its own rate. The export maps one onto the other without losing a measured sample:

* **Frames** are the ticks ``tau_k = k / fps`` of the episode (default fps: the action
  stream's rate), from 0 until every sample of every stream has been covered.
* **Cameras** become one MP4 per camera; frame ``k`` shows the latest image captured at or
  before ``tau_k`` (the schedule rule); before a camera's first image the frame is black and
  its ``sample_index.<stream>`` is -1. A camera image is *dropped* when two arrive within one
  frame period; the export refuses that unless ``allow_dropped_frames`` (raise ``fps``).
* **Every other stream** (force-torque, proprioception, action, ...) becomes a per-frame window
  of its last ``W`` samples at or before ``tau_k`` (oldest first; shape ``[W, *shape]``, or the
  sample's own shape where ``W == 1``, as for the action at the action rate). ``W`` is the most
  samples the stream delivers within one frame period anywhere in the dataset, so the windows
  together hold every sample; slots before the stream's first sample are zeros with index -1.
* **True capture times**: for every stream, columns ``t_ns.<stream>`` (int64 ns from the episode
  start, -1 where missing) and ``sample_index.<stream>`` (the sample's index in the episode, -1
  where missing), shaped like the window. They start with neither ``observation.`` nor
  ``action``, so LeRobot policies do not take them for inputs.
* ``observation.state`` (float32): the latest sample of each non-camera observation stream,
  concatenated (names ``<stream>.<i>``), for LeRobot policies that want one state vector; it is
  derived, and the import ignores it.
* ``meta/mrest.json`` keeps the stream specs, windows, suite record and per-episode split,
  task, instruction, meta and end time, so :func:`mrest.data.export.lerobot_import.import_lerobot`
  rebuilds the multi-rate store. The instruction is LeRobot's task string.

What a round trip (export, then import) keeps: every sample of every non-camera stream,
bit-exact, with its capture time; every camera image that was exported (all of them unless
``allow_dropped_frames``), with its exact capture time, and its pixels **bit-exact** with
``codec="h264-lossless"`` (libx264rgb at quantiser 0) or **within lossy H.264 tolerance** with
the default ``codec="h264"`` (yuv420p, crf 18: on MT-Coarse renders a mean absolute error of a
few levels out of 255; see ``docs/lerobot.md``).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mrest.data.errors import DatasetError
from mrest.data.export import lerobot_format as lf
from mrest.outputs import OutputPathError, check_output_dir, write_marker
from mrest.schedule import latest_at_or_before, num_ticks, tick_time_ns, window_indices
from mrest.streams import StreamKind, StreamSpec

__all__ = ["EXPORT_FORMAT", "export_lerobot", "feature_keys"]

EXPORT_FORMAT = "mrest-lerobot-export"
EXPORT_VERSION = 1
OUTPUT_KIND = "lerobot-export"


@dataclass(frozen=True)
class _Plan:
    """How one stream is exported."""

    spec: StreamSpec
    key: str          # LeRobot feature name
    video: bool
    window: int       # samples per frame (cameras: 1)

    @property
    def sample_shape(self) -> tuple[int, ...]:
        return self.spec.shape or (1,)

    @property
    def feature_shape(self) -> tuple[int, ...]:
        if self.video or self.window == 1:
            return self.sample_shape
        return (self.window, *self.sample_shape)

    @property
    def time_shape(self) -> tuple[int, ...]:
        return (1,) if self.video or self.window == 1 else (self.window,)


def _is_camera(spec: StreamSpec) -> bool:
    return (spec.kind == StreamKind.RGB and len(spec.shape) == 3 and spec.shape[2] == 3
            and spec.dtype == "uint8")


def feature_keys(streams: dict[str, StreamSpec]) -> dict[str, str]:
    """stream name -> LeRobot feature name: cameras ``observation.images.<name>``, the one
    action stream ``action`` (several: ``action.<name>``), others ``observation.<name>``."""
    actions = [n for n, s in streams.items() if s.kind == StreamKind.ACTION]
    keys = {}
    for name, spec in streams.items():
        if _is_camera(spec):
            keys[name] = f"observation.images.{name}"
        elif spec.kind == StreamKind.ACTION:
            keys[name] = "action" if len(actions) == 1 else f"action.{name}"
        else:
            keys[name] = f"observation.{name}"
    return keys


def _time_col(name: str) -> str:
    return f"t_ns.{name}"


def _index_col(name: str) -> str:
    return f"sample_index.{name}"


def resolve_fps(streams: dict[str, StreamSpec], fps: float | None) -> int:
    """The export's fps: ``fps`` or the action stream's rate; LeRobot needs an integer."""
    if fps is None:
        actions = [s for s in streams.values() if s.kind == StreamKind.ACTION]
        if not actions:
            raise DatasetError("the dataset has no action stream to take the fps from: pass "
                               "--fps")
        fps = next((s.rate_hz for s in actions if s.name == "action"), actions[0].rate_hz)
        what = f"the action rate {fps:g} Hz"
    else:
        what = f"--fps {fps:g}"
    if fps <= 0 or abs(fps - round(fps)) > 1e-9:
        raise DatasetError(f"LeRobot's fps is a positive integer; {what} is not (pass --fps N)")
    return int(round(fps))


def frame_times(t_end_ns: int, times: dict[str, np.ndarray], fps: int) -> np.ndarray:
    """(K,) int64 frame times ``k / fps`` from 0 until the episode end and the last sample of
    every stream are covered."""
    t_last = max((int(t[-1]) for t in times.values() if t.size), default=0)
    k = num_ticks(fps, max(int(t_end_ns), t_last))
    if tick_time_ns(k - 1, fps) < t_last:
        k += 1
    return tick_time_ns(np.arange(k), fps)


def _samples_per_frame(t: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(K,) samples of ``t`` that arrive in each frame period ``(tau_{k-1}, tau_k]``."""
    last = np.asarray(latest_at_or_before(t, tau), dtype=np.int64)
    return np.diff(np.concatenate([[-1], last]))


def _plan(ds: Any, fps: int, allow_dropped: bool) -> tuple[list[_Plan], dict[str, int]]:
    keys = feature_keys(ds.streams)
    if len(set(keys.values())) != len(keys):
        raise DatasetError(f"stream names map to clashing LeRobot features: {keys}",
                           path=ds.path)
    windows = {n: 1 for n in ds.streams}
    dropped = {n: 0 for n in ds.streams if _is_camera(ds.streams[n])}
    first_drop: dict[str, int] = {}
    for ep in ds.episodes:
        times = {n: ds.times(ep.index, n) for n in ds.streams}
        tau = frame_times(ep.t_end_ns, times, fps)
        for n, t in times.items():
            c = _samples_per_frame(t, tau)
            windows[n] = max(windows[n], int(c.max(initial=1)))
            if n in dropped:
                lost = int(np.maximum(c - 1, 0).sum())
                dropped[n] += lost
                if lost and n not in first_drop:
                    first_drop[n] = ep.index
    if not allow_dropped:
        for n, lost in dropped.items():
            if lost:
                raise DatasetError(
                    f"at {fps} fps, {lost} images would be dropped (two within one frame period;"
                    f" camera rate {ds.streams[n].rate_hz:g} Hz): pass a higher --fps, or "
                    "--allow-dropped-frames", path=ds.path, episode=first_drop[n], stream=n)
    plans = [_Plan(spec, keys[n], _is_camera(spec), 1 if _is_camera(spec) else windows[n])
             for n, spec in ds.streams.items()]
    return plans, dropped


def _state_streams(plans: list[_Plan]) -> list[_Plan]:
    if any(p.key == "observation.state" for p in plans):
        return []
    return [p for p in plans if not p.video and p.spec.kind != StreamKind.ACTION]


def _features(plans: list[_Plan], fps: int, codec: str) -> dict[str, dict[str, Any]]:
    feats: dict[str, dict[str, Any]] = {}
    for p in plans:
        if p.video:
            h, w, _ = p.spec.shape
            feats[p.key] = {"dtype": "video", "shape": [h, w, 3],
                            "names": ["height", "width", "channels"],
                            "info": lf.video_info(codec, fps, h, w)}
        else:
            names = ([f"{p.spec.name}_{i}" for i in range(p.sample_shape[0])]
                     if len(p.feature_shape) == 1 else None)
            feats[p.key] = {"dtype": p.spec.dtype, "shape": list(p.feature_shape),
                            "names": names}
    state = _state_streams(plans)
    if state:
        names = [f"{p.spec.name}.{i}" for p in state for i in range(int(np.prod(p.sample_shape)))]
        feats["observation.state"] = {"dtype": "float32", "shape": [len(names)], "names": names}
    for p in plans:
        for col in (_time_col(p.spec.name), _index_col(p.spec.name)):
            feats[col] = {"dtype": "int64", "shape": list(p.time_shape), "names": None}
    feats.update({k: dict(v) for k, v in lf.DEFAULT_FEATURES.items()})
    return feats


class _Files:
    """The data parquet and the per-camera MP4 files being written, rolled over at LeRobot's
    size limits (an episode never spans two files)."""

    def __init__(self, root: Path, plans: list[_Plan], fps: int, codec: str):
        self.root, self.fps, self.codec = root, fps, codec
        self.cams = [p for p in plans if p.video]
        self.data_n, self.data_bytes, self.data_writer = 0, 0, None
        self.video_n = {p.key: 0 for p in self.cams}
        self.videos: dict[str, lf.VideoWriter] = {}
        self.video_files = 0

    def data(self, table: Any) -> tuple[int, int]:
        _, pq = lf.require_pyarrow()
        if self.data_writer is not None and (
                self.data_bytes + table.nbytes > lf.DATA_FILE_SIZE_MB * 2**20):
            self.data_writer.close()
            self.data_writer, self.data_n, self.data_bytes = None, self.data_n + 1, 0
        chunk, file = lf.chunk_file(self.data_n)
        if self.data_writer is None:
            path = self.root / lf.DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.data_writer = pq.ParquetWriter(path, table.schema, compression="snappy")
        self.data_writer.write_table(table)
        self.data_bytes += table.nbytes
        return chunk, file

    def video(self, p: _Plan) -> tuple[lf.VideoWriter, int, int]:
        w = self.videos.get(p.key)
        if w is not None and w.size_bytes() >= lf.VIDEO_FILE_SIZE_MB * 2**20:
            w.close()
            del self.videos[p.key]
            self.video_n[p.key] += 1
            w = None
        chunk, file = lf.chunk_file(self.video_n[p.key])
        if w is None:
            path = self.root / lf.VIDEO_PATH.format(video_key=p.key, chunk_index=chunk,
                                                    file_index=file)
            h, wd, _ = p.spec.shape
            w = self.videos[p.key] = lf.VideoWriter(path, self.fps, self.codec, h, wd)
            self.video_files += 1
        return w, chunk, file

    def close(self) -> None:
        if self.data_writer is not None:
            self.data_writer.close()
            self.data_writer = None
        for w in self.videos.values():
            w.close()
        self.videos.clear()


def _gather(times: np.ndarray, idx: np.ndarray) -> np.ndarray:
    if times.size == 0:
        return np.full(idx.shape, -1, dtype=np.int64)
    return np.where(idx >= 0, times[np.maximum(idx, 0)], -1).astype(np.int64)


def _episode(ds: Any, ep: Any, plans: list[_Plan], fps: int, task_index: int, first_row: int,
             files: _Files, stats: dict[str, lf.Stats]) -> dict[str, Any]:
    pa, _ = lf.require_pyarrow()
    times = {p.spec.name: ds.times(ep.index, p.spec.name) for p in plans}
    tau = frame_times(ep.t_end_ns, times, fps)
    k = tau.size
    cols: dict[str, Any] = {}
    ep_stats: dict[str, lf.Stats] = {}
    row: dict[str, Any] = {"episode_index": ep.index, "tasks": [ep.instruction], "length": k}
    state_parts = []
    state = {p.spec.name for p in _state_streams(plans)}
    for p in plans:
        name = p.spec.name
        last = np.asarray(latest_at_or_before(times[name], tau), dtype=np.int64)  # (K,)
        st = ep_stats.setdefault(p.key, lf.Stats())
        if p.video:
            frames = ds.read(ep.index, name, last)  # (K, H, W, 3); -1 -> black
            writer, chunk, file = files.video(p)
            row.update({f"videos/{p.key}/chunk_index": chunk,
                        f"videos/{p.key}/file_index": file,
                        f"videos/{p.key}/from_timestamp": writer.frames / fps,
                        f"videos/{p.key}/to_timestamp": (writer.frames + k) / fps})
            writer.write(frames)
            st.add_images(frames[last >= 0])
            idx = last
        else:
            idx = window_indices(last, p.window)  # (K, W), oldest first
            x = ds.read(ep.index, name, idx).reshape(k, p.window, *p.sample_shape)
            valid = (idx >= 0).reshape(k, p.window, *([1] * len(p.sample_shape)))
            if p.window == 1:
                x, idx, valid = x[:, 0], idx[:, 0], valid[:, 0]
            cols[p.key] = lf.to_arrow(x, p.spec.dtype, p.feature_shape)
            st.add(x, valid)
            if name in state:
                latest = ds.read(ep.index, name, last).reshape(k, -1).astype(np.float32)
                state_parts.append(latest)
        cols[_time_col(name)] = lf.to_arrow(_gather(times[name], idx), "int64", p.time_shape)
        cols[_index_col(name)] = lf.to_arrow(idx, "int64", p.time_shape)
    if state_parts:
        x = np.concatenate(state_parts, axis=1)
        cols["observation.state"] = lf.to_arrow(x, "float32", (x.shape[1],))
        ep_stats.setdefault("observation.state", lf.Stats()).add(x)
    frame = np.arange(k, dtype=np.int64)
    cols["timestamp"] = pa.array((frame / fps).astype(np.float32))
    cols["frame_index"] = pa.array(frame)
    cols["episode_index"] = pa.array(np.full(k, ep.index, dtype=np.int64))
    cols["index"] = pa.array(first_row + frame)
    cols["task_index"] = pa.array(np.full(k, task_index, dtype=np.int64))
    for col in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        ep_stats.setdefault(col, lf.Stats()).add(cols[col].to_numpy())
    chunk, file = files.data(pa.table(cols))
    row.update({"data/chunk_index": chunk, "data/file_index": file,
                "dataset_from_index": first_row, "dataset_to_index": first_row + k,
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    video_keys = {p.key for p in plans if p.video}
    for key, st in ep_stats.items():
        stats.setdefault(key, lf.Stats()).merge(st)
        for stat, v in st.to_dict((3, 1, 1) if key in video_keys else ()).items():
            row[f"stats/{key}/{stat}"] = v
    return row


def _splits(episodes: list[Any]) -> dict[str, str]:
    """LeRobot's ``splits`` ("name": "a:b"): each split whose episodes are one contiguous range
    (meta/mrest.json keeps every episode's split)."""
    out = {}
    for split in dict.fromkeys(e.split for e in episodes):
        idx = [e.index for e in episodes if e.split == split]
        if idx == list(range(idx[0], idx[-1] + 1)):
            out[split] = f"{idx[0]}:{idx[-1] + 1}"
    return out


def export_lerobot(src: str | os.PathLike, out: str | os.PathLike, fps: float | None = None,
                   codec: str = "h264", allow_dropped_frames: bool = False) -> dict[str, Any]:
    """Export the multi-rate dataset ``src`` as a LeRobot v3.0 dataset at ``out``.

    ``out`` must be absent or empty (nothing existing is written into or deleted); the export is
    written beside it and moved into place only when complete, so a failure leaves no ``out``.
    ``fps``: frames per second (default: the action stream's rate; an integer). ``codec``:
    ``"h264"`` (lossy, what every decoder reads) or ``"h264-lossless"`` (bit-exact pixels).
    Returns a summary (paths, fps, counts, windows, dropped camera images). Raises
    :class:`DatasetError` for bad input (module docstring: what is kept).
    """
    from mrest.data.store import Dataset

    lf.require_pyarrow()
    if codec not in lf.VIDEO_CODECS:
        raise DatasetError(f"unknown video codec {codec!r} (choose from "
                           f"{', '.join(lf.VIDEO_CODECS)})")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputPathError(f"OUT {str(out)!r} exists and is not an empty directory; pass a "
                              "new path")
    check_output_dir(out, OUTPUT_KIND, "OUT")
    ds = Dataset.open(src, validate=False)
    if not ds.episodes:
        raise DatasetError("the dataset has no committed episodes", path=ds.path)
    fps_i = resolve_fps(ds.streams, fps)
    plans, dropped = _plan(ds, fps_i, allow_dropped_frames)
    tasks = list(dict.fromkeys(e.instruction for e in ds.episodes))
    tmp = lf.tmp_sibling(out.resolve())
    shutil.rmtree(tmp, ignore_errors=True)
    files = _Files(tmp, plans, fps_i, codec)
    try:
        (tmp / "meta").mkdir(parents=True)
        stats: dict[str, lf.Stats] = {}
        rows, total = [], 0
        for ep in ds.episodes:
            rows.append(_episode(ds, ep, plans, fps_i, tasks.index(ep.instruction), total,
                                 files, stats))
            total += rows[-1]["length"]
        files.close()
        _write_meta(tmp, ds, plans, rows, stats, tasks, fps_i, codec, total)
        write_marker(tmp, OUTPUT_KIND)
        lf.publish_dir(tmp, out.resolve())
    except BaseException:
        files.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": str(out), "source": str(ds.path), "format": "lerobot",
            "codebase_version": lf.CODEBASE_VERSION, "fps": fps_i, "codec": codec,
            "episodes": len(rows), "frames": total, "tasks": len(tasks),
            "video_files": files.video_files,
            "windows": {p.spec.name: p.window for p in plans if not p.video},
            "features": {p.spec.name: p.key for p in plans},
            "dropped_camera_images": dropped}


def _write_meta(root: Path, ds: Any, plans: list[_Plan], rows: list[dict[str, Any]],
                stats: dict[str, lf.Stats], tasks: list[str], fps: int, codec: str,
                total: int) -> None:
    pa, pq = lf.require_pyarrow()
    features = _features(plans, fps, codec)
    video_keys = {p.key for p in plans if p.video}
    suite = ds.suite if isinstance(ds.suite, dict) else {}
    info = {
        "codebase_version": lf.CODEBASE_VERSION,
        "robot_type": str(suite.get("robot_type") or suite.get("name") or "unknown"),
        "total_episodes": len(rows), "total_frames": total, "total_tasks": len(tasks),
        "chunks_size": lf.CHUNKS_SIZE, "data_files_size_in_mb": lf.DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": lf.VIDEO_FILE_SIZE_MB, "fps": fps,
        "splits": _splits(ds.episodes), "data_path": lf.DATA_PATH,
        "video_path": lf.VIDEO_PATH if video_keys else None, "features": features,
    }
    (root / lf.INFO_PATH).write_text(json.dumps(info, indent=4) + "\n")
    lf.write_tasks(root / lf.TASKS_PATH, tasks)
    ep_path = root / lf.EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), ep_path)
    st = {k: s.to_dict((3, 1, 1) if k in video_keys else ()) for k, s in stats.items()}
    (root / lf.STATS_PATH).write_text(json.dumps(st, indent=1) + "\n")
    from mrest import __version__

    record = {
        "format": EXPORT_FORMAT, "format_version": EXPORT_VERSION,
        "written_by": f"mrest {__version__}", "source": str(ds.path), "fps": fps,
        "codec": codec, "suite": ds.suite,
        "streams": [{"spec": p.spec.to_dict(), "feature": p.key, "video": p.video,
                     "window": p.window, "time_column": _time_col(p.spec.name),
                     "index_column": _index_col(p.spec.name)} for p in plans],
        "derived_features": ["observation.state"] if "observation.state" in features
        and not any(p.key == "observation.state" for p in plans) else [],
        "episodes": [{"index": e.index, "instruction": e.instruction, "split": e.split,
                      "task": e.task, "meta": e.meta, "t_end_ns": e.t_end_ns,
                      "length": dict(e.length)} for e in ds.episodes],
    }
    (root / lf.MREST_PATH).write_text(json.dumps(record, indent=1) + "\n")
