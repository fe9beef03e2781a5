"""Per-stage inference latency (ms, batch 1) and parameter counts at both presets.

Beside the paper's figures (GTX-1080Ti): VLM about 0.1 s; wrist model 25M parameters and
0.04 s; head 250K parameters and 0.005 s. Weights are random (timing does not depend on them):
``paper`` uses a randomly initialised ViT-B/32 CLIP loaded through the real hf-clip path at
224 px, ``cpu`` the mini backbone's default architecture.

    nice -n 10 .venv/bin/python benchmarks/stage_latency.py [--repeats 20] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch

from mrest.configs import preset
from mrest.envs.suites.coarse import default_stages
from mrest.models.factory import build_policy
from mrest.models.vlm import build_backbone
from mrest.policy_api import StageInputs
from mrest.streams import StreamKind, StreamSpec

PAPER = {"slow_s": 0.1, "mid_params": 25_000_000, "mid_s": 0.04, "fast_params": 250_000,
         "fast_s": 0.005, "device": "GTX-1080Ti"}


def coarse_streams(tp_hw: int, wrist_hw: int) -> dict[str, StreamSpec]:
    specs = [StreamSpec("third_person_rgb", StreamKind.RGB, (tp_hw, tp_hw, 3), "uint8", 30.0),
             StreamSpec("wrist_rgb", StreamKind.RGB, (wrist_hw, wrist_hw, 3), "uint8", 30.0),
             StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0),
             StreamSpec("proprio", StreamKind.PROPRIO, (4,), "float32", 250.0),
             StreamSpec("action", StreamKind.ACTION, (4,), "float32", 75.0)]
    return {s.name: s for s in specs}


def time_ms(fn, repeats: int, warmup: int = 3) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(statistics.median(ts), 3), "min_ms": round(min(ts), 3)}


def measure(name: str, repeats: int, tmp: str) -> dict:
    cfg = preset(name)
    if name == "paper":
        from mrest.models.vlm.tiny_clip import save_random_vit_b

        vlm = build_backbone("hf-clip", path=save_random_vit_b(f"{tmp}/vit_b32"))
        streams = coarse_streams(224, 224)
        vlm_desc = "hf-clip ViT-B/32 (random init, 224 px)"
    else:
        vlm = build_backbone("mini", pretrained=False)
        streams = coarse_streams(96, 64)
        vlm_desc = "mini default architecture (random init, 64 px)"
    policy = build_policy(cfg, streams, default_stages(), backbone=vlm).eval()
    instr = ["pick up the red block"]
    policy.text_embedding(instr)  # memoised per instruction, as at run time
    tp = streams["third_person_rgb"].shape
    wr = streams["wrist_rgb"].shape
    slow_in = StageInputs(streams={"third_person_rgb": torch.randint(0, 255, (1, 1, *tp),
                                                                     dtype=torch.uint8)},
                          instruction=instr)
    mid_in = StageInputs(streams={"wrist_rgb": torch.randint(0, 255, (1, 1, *wr),
                                                             dtype=torch.uint8)},
                         instruction=instr)
    fast_in = StageInputs(streams={"force_torque": torch.randn(1, 1, 6),
                                   "proprio": torch.randn(1, 1, 4)}, instruction=instr)
    with torch.inference_mode():
        tokens = policy.stage_forward("slow", slow_in)
        mid_in.upstream["slow"] = tokens
        cls = policy.stage_forward("mid", mid_in)
        fast_in.upstream["mid"] = cls
        timing = {
            "slow": time_ms(lambda: policy.stage_forward("slow", slow_in), repeats),
            "slow_vlm_only": time_ms(lambda: policy.vlm_features(
                slow_in.streams["third_person_rgb"][:, -1]), repeats),
            "mid": time_ms(lambda: policy.stage_forward("mid", mid_in), repeats),
            "fast": time_ms(lambda: policy.stage_forward("fast", fast_in), repeats * 5),
        }
    return {"vlm": vlm_desc, "third_person_px": policy.tp_size,
            "wrist_px": cfg.policy.wrist_image_size, "params": policy.stage_parameters(),
            "latency": timing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--presets", default="cpu,paper")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = {"benchmark": "stage_latency", "batch": 1, "threads": args.threads,
           "weights": "random (timing only)", "paper": PAPER, "presets": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.presets.split(","):
            out["presets"][name] = measure(name, args.repeats, tmp)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
