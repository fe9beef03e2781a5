"""``mrest data inspect|validate PATH``: look at a multi-rate dataset from the shell;
``mrest data export|import --format lerobot DIR OUT``: LeRobot v3.0 out and in
(:mod:`mrest.data.export`)."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="inspect and validate multi-rate datasets")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    ins = dsub.add_parser("inspect", help="episodes, streams, measured rates, splits")
    ins.add_argument("path", help="dataset directory")
    ins.add_argument("--json", action="store_true", help="print JSON instead of tables")
    ins.add_argument("--no-validate", action="store_true",
                     help="skip reading every chunk (checksums are then not all verified)")
    ins.set_defaults(func=run_inspect)

    val = dsub.add_parser("validate", help="check every chunk, checksum and timestamp")
    val.add_argument("path", help="dataset directory")
    val.set_defaults(func=run_validate)

    exp = dsub.add_parser("export", help="write a multi-rate dataset as a LeRobot v3.0 dataset")
    exp.add_argument("--format", required=True, choices=["lerobot"], help="output format")
    exp.add_argument("path", metavar="DIR", help="multi-rate dataset directory")
    exp.add_argument("out", metavar="OUT", help="new (or empty) output directory")
    exp.add_argument("--fps", type=float, default=None,
                     help="frames per second, an integer (default: the action stream's rate)")
    exp.add_argument("--lossless", action="store_true",
                     help="bit-exact video (H.264 on RGB at quantiser 0; larger files)")
    exp.add_argument("--allow-dropped-frames", action="store_true",
                     help="export even where a camera delivers two images within one frame "
                          "period (the earlier one is then not exported)")
    exp.add_argument("--json", action="store_true", help="print the summary as JSON")
    exp.set_defaults(func=run_export)

    imp = dsub.add_parser("import", help="bring a LeRobot v3.0 dataset into the multi-rate store")
    imp.add_argument("--format", required=True, choices=["lerobot"], help="input format")
    imp.add_argument("path", metavar="DIR", help="LeRobot v3.0 dataset directory")
    imp.add_argument("out", metavar="OUT", help="new (or empty) dataset directory")
    imp.add_argument("--single-rate", action="store_true",
                     help="read an mrest export like any LeRobot dataset: one stream per "
                          "feature at the dataset's fps (default: rebuild native rates from "
                          "meta/mrest.json where present)")
    imp.add_argument("--json", action="store_true", help="print the summary as JSON")
    imp.set_defaults(func=run_import)


def _open(path: str, validate: bool):
    from mrest.cli import UserError
    from mrest.data.store import Dataset, DatasetError

    try:
        return Dataset.open(path, validate=validate)
    except DatasetError as e:
        raise UserError(str(e)) from e


def rate_fit(times: list[np.ndarray]) -> dict[str, float | int | None]:
    """Measure a stream's rate from its capture times (pooled over episodes).

    ``rate_hz``: a least-squares fit of capture time against the sample's nominal index, where
    an interval of about ``m`` median intervals counts as ``m - 1`` dropped samples -- robust to
    jitter (it averages out over the episode) and to dropped frames. ``median_rate_hz``: one
    over the median interval. ``dropped``: the dropped samples the fit inferred. ``None`` where
    there are fewer than two samples.
    """
    diffs = [np.diff(t) for t in times if t.size > 1]
    out: dict[str, float | int | None] = {"rate_hz": None, "median_rate_hz": None,
                                          "dropped": 0}
    if not diffs:
        return out
    p0 = float(np.median(np.concatenate(diffs)))
    if p0 <= 0:
        return out
    num = den = 0.0
    dropped = 0
    for t in times:
        if t.size < 2:
            continue
        steps = np.maximum(1, np.rint(np.diff(t) / p0)).astype(np.int64)
        k = np.concatenate([[0], np.cumsum(steps)]).astype(np.float64)  # nominal indices
        kc, tc = k - k.mean(), t.astype(np.float64) - t.mean()
        num += float(kc @ tc)
        den += float(kc @ kc)
        dropped += int((steps - 1).sum())
    out.update(rate_hz=NS_PER_S * den / num if num > 0 else None,
               median_rate_hz=NS_PER_S / p0, dropped=dropped)
    return out


def summarize(ds: Any) -> dict[str, Any]:
    """The JSON summary printed by ``mrest data inspect --json``."""
    from mrest.data.store import DatasetError

    streams = []
    per_ep_rates: dict[int, dict[str, float | None]] = {e.index: {} for e in ds.episodes}
    for name, spec in ds.streams.items():
        try:
            times = [ds.times(e.index, name) for e in ds.episodes]
        except DatasetError as err:
            from mrest.cli import UserError

            raise UserError(str(err)) from err
        fit = rate_fit(times)
        rate = fit["rate_hz"]
        for e, t in zip(ds.episodes, times, strict=True):
            per_ep_rates[e.index][name] = rate_fit([t])["rate_hz"]
        streams.append({
            "name": name, "kind": str(spec.kind), "shape": list(spec.shape), "dtype": spec.dtype,
            "nominal_rate_hz": spec.rate_hz, "measured_rate_hz": rate,
            "median_rate_hz": fit["median_rate_hz"], "dropped": fit["dropped"],
            "rate_error": None if rate is None else rate / spec.rate_hz - 1.0,
            "samples": int(sum(t.size for t in times)),
            "episodes_without_samples": int(sum(t.size == 0 for t in times)),
        })
    episodes = [{
        "index": e.index, "split": e.split, "task": e.task, "instruction": e.instruction,
        "duration_s": e.duration_ns / NS_PER_S, "length": dict(e.length),
        "measured_rate_hz": per_ep_rates[e.index], "meta": e.meta,
    } for e in ds.episodes]
    return {
        "path": str(ds.path), "format_version": ds.format_version, "suite": ds.suite,
        "num_episodes": len(ds.episodes),
        "total_duration_s": sum(e.duration_ns for e in ds.episodes) / NS_PER_S,
        "splits": dict(Counter(e.split for e in ds.episodes)),
        "streams": streams, "episodes": episodes,
    }


def _fmt_rate(r: float | None) -> str:
    return "-" if r is None else f"{r:.2f}"


def format_table(s: dict[str, Any]) -> str:
    lines = [
        f"dataset {s['path']}  (format v{s['format_version']}, suite "
        f"{s['suite'].get('name', '?') if isinstance(s['suite'], dict) else '?'})",
        f"{s['num_episodes']} episodes, {s['total_duration_s']:.2f} s in total; splits: "
        + (", ".join(f"{k}={v}" for k, v in s["splits"].items()) or "-"),
        "",
        f"{'stream':<20} {'kind':<13} {'shape':<14} {'dtype':<8} {'nominal Hz':>10} "
        f"{'measured Hz':>11} {'median Hz':>9} {'samples':>8} {'dropped':>7} {'empty eps':>9}",
    ]
    for st in s["streams"]:
        lines.append(
            f"{st['name']:<20} {st['kind']:<13} {str(tuple(st['shape'])):<14} {st['dtype']:<8} "
            f"{st['nominal_rate_hz']:>10.2f} {_fmt_rate(st['measured_rate_hz']):>11} "
            f"{_fmt_rate(st['median_rate_hz']):>9} {st['samples']:>8} {st['dropped']:>7} "
            f"{st['episodes_without_samples']:>9}")
    lines += ["", f"{'ep':>4} {'split':<10} {'task':<12} {'dur s':>7}  "
              f"{'samples per stream':<40} instruction"]
    for e in s["episodes"]:
        counts = " ".join(str(n) for n in e["length"].values())
        lines.append(f"{e['index']:>4} {e['split']:<10} {e['task']:<12} "
                     f"{e['duration_s']:>7.2f}  {counts:<40} {e['instruction']}")
    return "\n".join(lines)


def run_inspect(args: argparse.Namespace) -> int:
    ds = _open(args.path, validate=not args.no_validate)
    summary = summarize(ds)
    print(json.dumps(summary, indent=1) if args.json else format_table(summary))
    return 0


def run_validate(args: argparse.Namespace) -> int:
    ds = _open(args.path, validate=True)
    n = sum(sum(e.length.values()) for e in ds.episodes)
    print(f"ok: {len(ds.episodes)} episodes, {len(ds.streams)} streams, {n} samples verified")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from mrest.data.export.lerobot import export_lerobot

    s = export_lerobot(args.path, args.out, fps=args.fps,
                       codec="h264-lossless" if args.lossless else "h264",
                       allow_dropped_frames=args.allow_dropped_frames)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    windows = ", ".join(f"{k}={v}" for k, v in s["windows"].items())
    dropped = sum(s["dropped_camera_images"].values())
    print(f"wrote LeRobot {s['codebase_version']} dataset {s['out']}: {s['episodes']} episodes, "
          f"{s['frames']} frames at {s['fps']} fps, {s['video_files']} videos ({s['codec']}); "
          f"samples per frame window: {windows or '-'}"
          + (f"; {dropped} camera images dropped" if dropped else ""))
    return 0


def run_import(args: argparse.Namespace) -> int:
    from mrest.data.export.lerobot_import import import_lerobot

    s = import_lerobot(args.path, args.out, single_rate=args.single_rate)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    streams = ", ".join(f"{k} {v['rate_hz']:g} Hz ({v['samples']})"
                        for k, v in s["streams"].items())
    print(f"wrote multi-rate dataset {s['out']} ({s['mode']}): {s['episodes']} episodes; "
          f"streams: {streams}")
    return 0
