"""Where a training step's time goes, per arm of ``train_throughput.py`` (cpu preset).

Same setup as ``train_throughput.py`` (both arms on their own copy of one policy, images in
RAM, instruction memo filled, steps alternating between the arms), plus timers around the
frozen VLM, the wrist augmentation, the wrist CNN, the camera fusion and the head (forward),
and the fusion's and head's backward (the rest of the backward is the wrist CNN, the slow
adapter and the embeddings: their inputs need no gradient, so no module hook can time them).
Timers add some overhead: the totals run ~10-15 % above ``train_throughput.py``'s. The backward
hooks leave each step's graph in a reference cycle, so a garbage collection runs after every
step, outside the timed parts (left to itself it lands in the next batch assembly, +10 ms).

    nice -n 10 .venv/bin/python benchmarks/train_step_breakdown.py --data D --steps 20
"""

from __future__ import annotations

import argparse
import collections
import copy
import gc
import json
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import torch

from mrest.configs import apply_overrides, preset
from mrest.data.store import Dataset
from mrest.models.factory import build_policy, policy_stages
from mrest.train.feature_cache import FeatureCache
from mrest.train.loop import fit_to_data, policy_train_data, preload_images, train_step
from mrest.train.optim import make_optimizer
from train_throughput import vlm_for_cpu_preset


def _timed(fn, key: str, acc: dict[str, float]):
    def wrapped(*a, **k):
        t0 = time.perf_counter()
        out = fn(*a, **k)
        acc[key] += time.perf_counter() - t0
        return out
    return wrapped


def instrument(policy, acc: dict[str, float]) -> None:
    """Forward timers on the policy's parts; backward timers where a module hook can see it."""
    policy.vlm_features = _timed(policy.vlm_features, "forward.vlm", acc)
    policy.wrist_input = _timed(policy.wrist_input, "forward.wrist_augment", acc)
    for name in ("wrist", "fusion", "head"):
        mod, start = getattr(policy, name), {}
        mod.forward = _timed(mod.forward, f"forward.{'wrist_cnn' if name == 'wrist' else name}",
                             acc)
        if name == "wrist":
            continue
        mod.register_full_backward_pre_hook(
            lambda m, g, s=start: s.__setitem__("t", time.perf_counter()))
        mod.register_full_backward_hook(
            lambda m, gi, go, s=start, n=name: acc.__setitem__(
                f"backward.{n}", acc[f"backward.{n}"] + time.perf_counter() - s["t"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=0, help="first N train episodes (0 = all)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = apply_overrides(preset("cpu"), args.overrides)
    ds = Dataset.open(args.data, validate=False)
    with TemporaryDirectory() as tmp:
        vlm, vlm_desc = vlm_for_cpu_preset("mini", tmp)
        policy = build_policy(cfg, ds.streams, policy_stages(cfg, ds.suite, ds.streams),
                              backbone=vlm, suite=ds.suite)
        use = ds.episodes_in_split("train")[:args.episodes] if args.episodes else None
        tdata = policy_train_data(ds, policy, episodes=use)
        fit_to_data(cfg, policy, tdata)  # normaliser, keypoint centre, loss weights
        # both cameras: the naive arm reads third-person images, the cached arm does not
        preload_images(cfg, policy, tdata, cache=None)
        cache = FeatureCache.open(Path(tmp) / "cache", ds, policy,
                                  tdata.third_person_frames(policy.tp_stream))
        policy.text_embedding(sorted({ds.episodes[e].instruction for e in tdata.episodes}))
        arms = {}
        naive_policy = copy.deepcopy(policy)  # before any timer is attached
        for name, grouped in (("cached_grouped", True), ("naive", False)):
            pol = policy if grouped else naive_policy
            acc: dict[str, float] = collections.defaultdict(float)
            instrument(pol, acc)
            params = pol.trainable_parameters()
            opt = make_optimizer(params, cfg.train.lr, cfg.train.weight_decay,
                                 fused=cfg.train.fused_adamw)
            pol.train()
            batches = tdata.epoch_batches(0, cfg.train.batch_size, grouped, 0,
                                          steps=args.steps + 1)
            arms[name] = (pol, cache if grouped else None, grouped, acc, params, opt, batches)
        for i in range(args.steps + 1):
            for pol, c, grouped, acc, params, opt, batches in arms.values():
                if i == 1:
                    acc.clear()  # step 0 warms up
                gc.collect()
                marks = [time.perf_counter()]
                b = tdata.make_batch(batches[i], c, dedupe=grouped)
                marks.append(time.perf_counter())
                train_step(pol, opt, b, params, cfg.train.grad_clip, marks)
                for k, a, z in zip(("batch_assembly", "forward", "backward", "clip_and_adamw"),
                                   marks[:-1], marks[1:], strict=True):
                    acc[k] += z - a
    out = {"benchmark": "train_step_breakdown", "preset": "cpu", "vlm": vlm_desc,
           "threads": args.threads, "steps_timed": args.steps,
           "policy": {k: getattr(cfg.policy, k) for k in ("target_token", "goal_token",
                                                          "wrist_keypoint", "grounding_prior")},
           "keypoint_loss_weight": cfg.train.keypoint_loss_weight, "ms_per_step": {}}
    for name, (*_, acc, _p, _o, _b) in arms.items():
        ms = {k: round(1000 * v / args.steps, 2) for k, v in sorted(acc.items())}
        ms["backward.rest"] = round(ms["backward"] - ms.get("backward.fusion", 0.0)
                                    - ms.get("backward.head", 0.0), 2)
        ms["total"] = round(sum(ms[k] for k in ("batch_assembly", "forward", "backward",
                                                "clip_and_adamw")), 2)
        out["ms_per_step"][name] = ms
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
