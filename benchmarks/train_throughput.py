"""Training throughput: frozen-feature cache + rate-aware batches vs the naive loop.

Same run, same data, same policy (``cpu`` preset), same number of steps each:

* ``cached_grouped``: third-person VLM tokens read from the feature cache (computed once,
  timed separately as a one-off cost), batches of whole groups of control ticks that share a
  mid tick, each distinct wrist frame / slow tick computed once per batch;
* ``naive``: the VLM recomputed for every sample, independent random control ticks, the whole
  chain run per sample.

A step is batch assembly + forward + backward + AdamW. Prints JSON with the ratio.

    nice -n 10 .venv/bin/python benchmarks/train_throughput.py [--data DIR] [--steps 15]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from mrest.configs import apply_overrides, preset
from mrest.data.store import Dataset
from mrest.models.factory import build_policy, suite_stages
from mrest.models.vlm import build_backbone
from mrest.train.data import TrainData
from mrest.train.feature_cache import FeatureCache
from mrest.train.optim import make_optimizer


def vlm_for_cpu_preset(kind: str, tmp: str) -> tuple[torch.nn.Module, str]:
    if kind == "vit-b32":
        from mrest.models.vlm.tiny_clip import save_random_vit_b

        return (build_backbone("hf-clip", path=save_random_vit_b(f"{tmp}/vit_b32")),
                "hf-clip ViT-B/32 size, random init (as with local CLIP weights)")
    try:
        from mrest.models.vlm.mini import ensure_mini_backbone

        path = ensure_mini_backbone(build_if_missing=False).path
        return build_backbone("mini", path=path), f"mini (pretrained build at {path})"
    except (FileNotFoundError, ImportError):
        return (build_backbone("mini", pretrained=False),
                "mini default architecture, random init (no build on this machine)")


def synthetic_coarse_like(path: Path, episodes: int) -> Path:
    from mrest.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(path, episodes=episodes, seconds=3.0, image_hw=(96, 96))


def run_mode(policy, tdata, cache, batches, grouped: bool) -> dict:
    opt = make_optimizer(policy.trainable_parameters(), 1e-4, 0.01)
    policy.train()
    n, mids, slows, t_total = 0, 0, 0, 0.0
    for i, idx in enumerate(batches):
        t0 = time.perf_counter()
        batch = tdata.make_batch(idx, policy.tp_stream, cache, dedupe=grouped)
        loss, _ = policy(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i > 0:  # first step warms up allocators and caches
            t_total += time.perf_counter() - t0
            n += len(idx)
            mids += len(batch.mid.instruction)
            slows += len(batch.slow.instruction)
    steps = len(batches) - 1
    return {"samples_per_s": round(n / t_total, 2), "s_per_step": round(t_total / steps, 4),
            "steps_timed": steps, "mean_mid_rows": round(mids / steps, 2),
            "mean_slow_rows": round(slows / steps, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="dataset (default: synthetic, MT-Coarse-like)")
    ap.add_argument("--episodes", type=int, default=6,
                    help="synthetic episodes to write, or with --data the first N episodes "
                         "used (0 = all)")
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--vlm", choices=("mini", "vit-b32"), default="mini",
                    help="mini: the offline default (its build if present, else random init "
                         "of the same architecture); vit-b32: a ViT-B/32-sized CLIP")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = apply_overrides(preset("cpu"), args.overrides)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data) if args.data else synthetic_coarse_like(Path(tmp) / "ds",
                                                                        args.episodes)
        ds = Dataset.open(data, validate=False)
        vlm, vlm_desc = vlm_for_cpu_preset(args.vlm, tmp)
        policy = build_policy(cfg, ds.streams, suite_stages(ds.suite, ds.streams), backbone=vlm)
        use = None
        if args.data and args.episodes:
            use = ds.episodes_in_split("train")[:args.episodes]
        tdata = TrainData(ds, policy.stages, episodes=use)
        policy.normalizer.fit(tdata.vector_samples(), action=tdata.action_stream)
        t0 = time.perf_counter()
        frames = tdata.third_person_frames(policy.tp_stream)
        cache = FeatureCache.open(Path(tmp) / "cache", ds, policy, frames)
        cache_s = time.perf_counter() - t0
        bs = cfg.train.batch_size
        grouped = tdata.epoch_batches(0, bs, True, 0, steps=args.steps + 1)
        naive = tdata.epoch_batches(0, bs, False, 0, steps=args.steps + 1)
        res_cached = run_mode(policy, tdata, cache, grouped, grouped=True)
        res_naive = run_mode(policy, tdata, None, naive, grouped=False)
        n_frames = sum(len(f) for f in frames.values())
        epoch_items = tdata.num_items
    ratio = res_cached["samples_per_s"] / res_naive["samples_per_s"]
    # the one-off cache build, amortised over one epoch of the cached loop
    epoch_s = epoch_items / res_cached["samples_per_s"]
    amortised = (epoch_items / res_naive["samples_per_s"]) / (epoch_s + cache_s)
    print(json.dumps({
        "benchmark": "train_throughput", "preset": "cpu", "batch_size": bs,
        "threads": args.threads, "data": str(args.data or "synthetic MT-Coarse-like"),
        "vlm": vlm_desc, "control_ticks_per_epoch": epoch_items,
        "cache": {"frames": n_frames, "offsets": cache.num_offsets,
                  "build_s": round(cache_s, 2)},
        "cached_grouped": res_cached, "naive": res_naive,
        "ratio": round(ratio, 2), "ratio_first_epoch_incl_cache_build": round(amortised, 2),
        "target_ratio": 10.0,
    }, indent=1))


if __name__ == "__main__":
    main()
