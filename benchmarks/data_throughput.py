"""Sampler throughput (samples/s with frames loaded) against a naive per-sample zarr read.

Both read the same synthetic multi-rate dataset and the same schedule picks (slow 5 Hz third-
person camera -> mid 20 Hz wrist camera -> fast 75 Hz force-torque window + proprio, action
label), measured side by side in one run, each from a cold cache:

* ``sampler_grouped``: :class:`MultiRateSampler` (``load=True``) + ``RateGroupedBatchSampler``
  + ``collate_multirate`` -- batched reads of distinct frames, chunks decoded once and cached;
* ``sampler_shuffled``: the same sampler with plain shuffled batches (no rate grouping);
* ``naive``: per sample, open each stream's zarr array and read every picked frame one by one.

Prints one JSON object; ``ratio`` = sampler_grouped / naive samples per second.

    python benchmarks/data_throughput.py [--episodes 4 --seconds 5 --hw 64 --batch 32]
                                         [--cache-mb 256]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import zarr

from mrest.data.sampler import MultiRateSampler, RateGroupedBatchSampler, collate_multirate
from mrest.data.store import Dataset
from mrest.data.synthetic import synthetic_stages, write_synthetic_dataset
from mrest.streams import StageSpec


def stages() -> tuple[StageSpec, ...]:
    slow, mid, fast = synthetic_stages()
    return (slow, mid, StageSpec(fast.name, fast.rate_hz, fast.streams, fast.upstream,
                                 history={"force_torque": 8}))


def run_sampler(path: Path, batches: list[list[int]], cache_mb: float) -> tuple[float, int]:
    ds = Dataset.open(path, validate=False, cache_bytes=int(cache_mb * 2**20))
    smp = MultiRateSampler(ds, stages(), load=True)
    t0 = time.perf_counter()
    n = 0
    for b in batches:
        batch = collate_multirate(smp.__getitems__(b))
        n += batch.tick.shape[0]
    return time.perf_counter() - t0, n


def run_naive(path: Path, items: list[int], max_seconds: float) -> tuple[float, int]:
    """Per sample: open the arrays, read each picked frame individually (what a first version
    of a multi-rate loader typically does)."""
    picks = MultiRateSampler(Dataset.open(path, validate=False), stages(), load=False)
    doc = json.loads((path / "mrest_dataset.json").read_text())
    t0 = time.perf_counter()
    n = 0
    for i in items:
        it = picks[i]
        ext = doc["episodes"][it["episode"]]["streams"]
        for d in it["stages"].values():
            for s, idx in d["stream_idx"].items():
                arr = zarr.open_array(path / "streams" / s / "data", mode="r")
                frames = [arr[ext[s]["start"] + j] if j >= 0 else np.zeros(arr.shape[1:],
                                                                           arr.dtype)
                          for j in idx]
                torch.from_numpy(np.stack(frames))
        arr = zarr.open_array(path / "streams" / "action" / "data", mode="r")
        torch.from_numpy(np.asarray(arr[ext["action"]["start"] + max(it["action_idx"], 0)]))
        n += 1
        if time.perf_counter() - t0 > max_seconds:
            break
    return time.perf_counter() - t0, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--hw", type=int, default=64, help="image height = width")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--cache-mb", type=float, default=256.0,
                    help="decoded-chunk cache of the sampler's Dataset")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs; best is kept")
    ap.add_argument("--naive-max-seconds", type=float, default=8.0,
                    help="stop the (slow) naive loop after this long; its rate is still exact")
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_synthetic_dataset(Path(tmp) / "ds", episodes=args.episodes,
                                       seconds=args.seconds, image_hw=(args.hw, args.hw))
        smp = MultiRateSampler(path, stages())
        grouped = list(RateGroupedBatchSampler(smp, args.batch, seed=0))
        order = np.random.default_rng(0).permutation(len(smp)).tolist()
        shuffled = [order[i:i + args.batch] for i in range(0, len(order), args.batch)]

        # Warm up imports and zarr's I/O thread pool so the first timed path is not penalised;
        # every timed path then starts from a fresh Dataset (cold chunk cache). The paths are
        # interleaved and the best of ``--repeats`` kept, to damp load from other processes.
        run_sampler(path, shuffled[:2], args.cache_mb)
        run_naive(path, order[:20], args.naive_max_seconds)
        best: dict[str, tuple[float, int]] = {}
        for _ in range(args.repeats):
            for key, fn in (("sampler_grouped", lambda: run_sampler(path, grouped, args.cache_mb)),
                            ("sampler_shuffled",
                             lambda: run_sampler(path, shuffled, args.cache_mb)),
                            ("naive", lambda: run_naive(path, order, args.naive_max_seconds))):
                t, n = fn()
                if key not in best or n / t > best[key][1] / best[key][0]:
                    best[key] = (t, n)
        (t_g, n_g), (t_s, n_s), (t_n, n_n) = (best[k] for k in ("sampler_grouped",
                                                                "sampler_shuffled", "naive"))
    rate = {"sampler_grouped": n_g / t_g, "sampler_shuffled": n_s / t_s, "naive": n_n / t_n}
    print(json.dumps({
        "benchmark": "data_throughput",
        "config": {"episodes": args.episodes, "seconds": args.seconds,
                   "image_hw": [args.hw, args.hw], "batch": args.batch,
                   "cache_mb": args.cache_mb, "repeats": args.repeats,
                   "stages": [s.to_dict() for s in stages()], "items": len(smp)},
        "samples_per_s": {k: round(v, 1) for k, v in rate.items()},
        "samples_timed": {"sampler_grouped": n_g, "sampler_shuffled": n_s, "naive": n_n},
        "ratio": round(rate["sampler_grouped"] / rate["naive"], 1),
        "ratio_shuffled_vs_naive": round(rate["sampler_shuffled"] / rate["naive"], 1),
        "ratio_grouped_vs_shuffled": round(rate["sampler_grouped"] / rate["sampler_shuffled"], 2),
    }, indent=1))


if __name__ == "__main__":
    main()
