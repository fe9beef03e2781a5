"""Training throughput: frozen-feature cache + rate-aware batches vs the naive loop.

Same run, same data, same policy (``cpu`` preset; each arm trains its own copy), the same
number of steps each, taken alternately so that both arms see the same machine load:

* ``cached_grouped``: third-person VLM tokens read from the feature cache (computed once,
  timed separately as a one-off cost), batches of whole groups of control ticks that share a
  mid tick, each distinct wrist frame / slow tick computed once per batch;
* ``naive``: the VLM recomputed for every sample, independent random control ticks, the whole
  chain run per sample.

A step is what ``mrest train`` runs: batch assembly + ``mrest.train.loop.train_step`` (forward,
backward, gradient clipping, AdamW, with the training config's optimiser kernel). Both arms
share every setting that is not caching or grouping: the same policy, optimiser, and image
streams held in RAM (``train.preload_images_mib``, loaded once and timed separately, like the
cache build). Prints JSON with the ratio and, per arm, where a step's time goes.

    nice -n 10 .venv/bin/python benchmarks/train_throughput.py [--data DIR] [--steps 15]
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time
from pathlib import Path

import torch

from mrest.configs import apply_overrides, preset
from mrest.data.store import Dataset
from mrest.models.factory import build_policy, policy_stages
from mrest.models.vlm import build_backbone
from mrest.train.feature_cache import FeatureCache
from mrest.train.loop import fit_to_data, policy_train_data, preload_images, train_step
from mrest.train.optim import make_optimizer


def vlm_for_cpu_preset(kind: str, tmp: str) -> tuple[torch.nn.Module, str]:
    if kind == "vit-b32":
        from mrest.models.vlm.tiny_clip import save_random_vit_b

        return (build_backbone("hf-clip", path=save_random_vit_b(f"{tmp}/vit_b32")),
                "hf-clip ViT-B/32 size, random init (as with local CLIP weights)")
    try:
        from mrest.pretrain.default_build import ensure_mini_backbone

        path = ensure_mini_backbone(build_if_missing=False).path
        return build_backbone("mini", path=path), f"mini (pretrained build at {path})"
    except (FileNotFoundError, ImportError):
        return (build_backbone("mini", pretrained=False),
                "mini default architecture, random init (no build on this machine)")


def synthetic_coarse_like(path: Path, episodes: int) -> Path:
    from mrest.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(path, episodes=episodes, seconds=3.0, image_hw=(96, 96))


PARTS = ("batch_assembly", "forward", "backward", "clip_and_adamw")


class Arm:
    """One training loop under test: its own copy of the policy and its own AdamW."""

    def __init__(self, policy, tdata, cache, batches, grouped: bool, tcfg):
        self.policy, self.tdata, self.cache, self.batches = policy, tdata, cache, batches
        self.grouped, self.tcfg = grouped, tcfg
        self.params = policy.trainable_parameters()
        self.opt = make_optimizer(self.params, tcfg.lr, tcfg.weight_decay,
                                  fused=tcfg.fused_adamw)
        self.n = self.mids = self.slows = 0
        self.parts = dict.fromkeys(PARTS, 0.0)
        policy.train()

    def step(self, i: int) -> None:
        idx = self.batches[i]
        marks = [time.perf_counter()]
        batch = self.tdata.make_batch(idx, self.cache,
                                      dedupe=self.grouped)
        marks.append(time.perf_counter())
        train_step(self.policy, self.opt, batch, self.params, self.tcfg.grad_clip, marks)
        if i > 0:  # first step warms up allocators and caches
            for k, a, b in zip(PARTS, marks[:-1], marks[1:], strict=True):
                self.parts[k] += b - a
            self.n += len(idx)
            names = [st.name for st in self.policy.stages]
            self.mids += len(batch.inputs[names[-2]].instruction)
            self.slows += len(batch.inputs[names[0]].instruction)

    def result(self) -> dict:
        steps = len(self.batches) - 1
        t_total = sum(self.parts.values())
        return {"samples_per_s": round(self.n / t_total, 2),
                "s_per_step": round(t_total / steps, 4), "steps_timed": steps,
                "mean_mid_rows": round(self.mids / steps, 2),
                "mean_slow_rows": round(self.slows / steps, 2),
                "ms_per_step": {k: round(1000 * v / steps, 2) for k, v in self.parts.items()}}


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
        policy = build_policy(cfg, ds.streams, policy_stages(cfg, ds.suite, ds.streams),
                              backbone=vlm, suite=ds.suite)
        use = None
        if args.data and args.episodes:
            use = ds.episodes_in_split("train")[:args.episodes]
        tdata = policy_train_data(ds, policy, episodes=use)
        fit_to_data(cfg, policy, tdata)  # normaliser, keypoint centre, loss weights
        t0 = time.perf_counter()
        # both cameras: the naive arm reads third-person images, the cached arm does not
        preloaded = bool(preload_images(cfg, policy, tdata, cache=None))
        preload_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        frames = tdata.third_person_frames(policy.tp_stream)
        cache = FeatureCache.open(Path(tmp) / "cache", ds, policy, frames)
        cache_s = time.perf_counter() - t0
        # instruction embeddings are memoised on first use (a one-off, like the cache): fill
        # the memo first so neither arm pays it inside the timed steps
        policy.text_embedding(sorted({ds.episodes[e].instruction for e in tdata.episodes}))
        bs = cfg.train.batch_size
        grouped = tdata.epoch_batches(0, bs, True, 0, steps=args.steps + 1)
        naive = tdata.epoch_batches(0, bs, False, 0, steps=args.steps + 1)
        arms = (Arm(policy, tdata, cache, grouped, True, cfg.train),
                Arm(copy.deepcopy(policy), tdata, None, naive, False, cfg.train))
        # steps alternate between the arms so both see the same machine load over time
        for i in range(args.steps + 1):
            for arm in arms:
                arm.step(i)
        res_cached, res_naive = (arm.result() for arm in arms)
        n_frames = sum(len(f) for f in frames.values())
        epoch_items = tdata.num_items
    ratio = res_cached["samples_per_s"] / res_naive["samples_per_s"]
    # the one-off cache build, amortised over one epoch of the cached loop (the image load,
    # both cameras, is charged to both arms)
    epoch_s = epoch_items / res_cached["samples_per_s"]
    amortised = ((epoch_items / res_naive["samples_per_s"] + preload_s)
                 / (epoch_s + cache_s + preload_s))
    print(json.dumps({
        "benchmark": "train_throughput", "preset": "cpu", "batch_size": bs,
        "threads": args.threads, "data": str(args.data or "synthetic MT-Coarse-like"),
        "vlm": vlm_desc, "control_ticks_per_epoch": epoch_items,
        "cache": {"frames": n_frames, "offsets": cache.num_offsets,
                  "build_s": round(cache_s, 2)},
        "images_in_ram": {"preloaded": bool(preloaded), "load_s": round(preload_s, 2)},
        "fused_adamw": cfg.train.fused_adamw,
        "policy": {k: getattr(cfg.policy, k) for k in ("target_token", "goal_token",
                                                       "wrist_keypoint", "grounding_prior")},
        "keypoint_loss_weight": cfg.train.keypoint_loss_weight,
        "cached_grouped": res_cached, "naive": res_naive,
        "ratio": round(ratio, 2), "ratio_first_epoch_incl_cache_build": round(amortised, 2),
        "target_ratio": 10.0,
    }, indent=1))


if __name__ == "__main__":
    main()
