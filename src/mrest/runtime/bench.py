"""``mrest bench runtime``: the multi-rate runtime against a synchronous loop, same policy, one run.

The policy has the paper's sizes with random weights (timing only): slow = a ViT-B/32-sized
``transformers.CLIPVisionModel`` at 224 px built from a config in code (no download), mid = the
project's FiLM ResNet-18 wrist network at 224 px plus a fusion layer over the cached slow
tokens, fast = a linear force-torque/proprio embedding and a 2-layer MLP head. Sensors come from
a :class:`~mrest.runtime.robots.replay.ReplayRobot` cycling random frames at native rates
(cameras 30 Hz, force-torque and proprio 250 Hz), so both modes see the same live streams.

(a) multi-rate: the real-time executor, one thread per stage at ``slow_hz`` / ``mid_hz`` /
``fast_hz``; (b) synchronous: one loop that runs slow, mid and fast back to back on the latest
samples as fast as it can (given every core). ``ratio = fast_hz / sync_hz``. Both modes run the
same :class:`~mrest.runtime.precision.PrecisionPolicy` wrapper (default ``auto``: bf16 slow and
mid stages where the CPU computes bf16 natively, else fp32; fp32 fast head) and the same GIL
switch interval, so the ratio compares schedules, not precisions.
"""

from __future__ import annotations

import os
import platform
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from mrest.policy_api import StagedPolicy, StageInputs
from mrest.runtime.precision import PrecisionConfig, cpu_bf16_support, with_precision
from mrest.streams import StageSpec, StreamKind, StreamSpec


def _coarse_rate(stage: str) -> float:
    """A stage's rate in MT-Coarse's default chain (the benchmark stands in for that policy)."""
    from mrest.envs.suites.coarse import default_stages

    return next(s.rate_hz for s in default_stages() if s.name == stage)


@dataclass(frozen=True)
class BenchConfig:
    """What the runtime benchmark runs."""

    duration_s: float = 10.0
    """Seconds of each mode (multi-rate, then synchronous)."""
    slow_hz: float = field(default_factory=lambda: _coarse_rate("slow"))
    """Slow (VLM) stage rate (default: MT-Coarse's chain, the suite that owns it)."""
    mid_hz: float = field(default_factory=lambda: _coarse_rate("mid"))
    """Mid (wrist + fusion) stage rate (default: MT-Coarse's chain)."""
    fast_hz: float = 200.0
    """Fast (head) stage rate."""
    image_size: int = 224
    """Side of both camera images."""
    intra_op_threads: int = 1
    """torch intra-op threads per stage thread in the multi-rate runtime."""
    sync_threads: int = 0
    """torch intra-op threads of the synchronous loop (0 = every core: its best case)."""
    background_nice: int = 0
    """OS niceness added to the slow and mid stage threads (0 = same priority as fast)."""
    action_rt_priority: int = 0
    """SCHED_FIFO priority of the multi-rate fast stage thread (0 = normal scheduling). The
    synchronous loop never gets it: real-time priority helps a thread that sleeps wake on time,
    and that loop never sleeps (compute-bound: on a quiet CPU it would change nothing, on a
    shared one it would only take cores from other jobs)."""
    warmup_iters: int = 3
    """Untimed forward passes of every stage before measuring."""
    precision: str = "auto"
    """Precision of the slow and mid stages in both modes (``fp32``, ``bf16`` or ``auto``; the
    fast head is fp32). auto by default: bf16 where the CPU computes it natively (AMX /
    AVX512-bf16), else fp32 (emulated bf16 is slower); the JSON records the choice, the CPU
    model and its flags."""
    channels_last: bool = True
    """channels_last conv weights in the slow and mid stages (both modes)."""
    gil_switch_interval_s: float = 0.0005
    """``sys.setswitchinterval`` during both modes (Python's default is 5 ms)."""


def _vit_b32(image_size: int) -> nn.Module:
    from transformers import CLIPVisionConfig, CLIPVisionModel

    cfg = CLIPVisionConfig(hidden_size=768, intermediate_size=3072, num_hidden_layers=12,
                           num_attention_heads=12, image_size=image_size, patch_size=32,
                           projection_dim=512)
    return CLIPVisionModel(cfg)


def _image(x: torch.Tensor) -> torch.Tensor:
    """(1, window, H, W, 3) uint8 -> (1, 3, H, W) float in [0, 1], newest sample."""
    return x[:, -1].permute(0, 3, 1, 2).float().div_(255.0)


class BenchPolicy(nn.Module):
    """A StagedPolicy with the paper's model sizes and random weights (timing only)."""

    def __init__(self, cfg: BenchConfig):
        super().__init__()
        from mrest.models.wrist import FiLMResNet

        s = cfg.image_size
        self.streams = {
            "third_person_rgb": StreamSpec("third_person_rgb", StreamKind.RGB, (s, s, 3),
                                           "uint8", 30.0),
            "wrist_rgb": StreamSpec("wrist_rgb", StreamKind.RGB, (s, s, 3), "uint8", 30.0),
            "force_torque": StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,),
                                       "float32", 250.0),
            "proprio": StreamSpec("proprio", StreamKind.PROPRIO, (4,), "float32", 250.0),
        }
        self.stages = (
            StageSpec("slow", cfg.slow_hz, ("third_person_rgb",)),
            StageSpec("mid", cfg.mid_hz, ("wrist_rgb",), ("slow",)),
            StageSpec("fast", cfg.fast_hz, ("force_torque", "proprio"), ("mid",)),
        )
        self.vlm = _vit_b32(s)
        self.text = nn.Parameter(torch.randn(1, 512) * 0.02)  # stands in for a text embedding
        self.wrist = FiLMResNet(cond_dim=512)
        self.fuse = nn.Sequential(nn.Linear(512 + 768, 256), nn.ReLU())
        self.ft_embed = nn.Linear(10, 256)
        self.head = nn.Sequential(nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(),
                                  nn.Linear(512, 4))
        self.eval()

    def reset(self) -> None:
        pass

    def sizes(self) -> dict[str, dict[str, Any]]:
        def n(*mods: nn.Module) -> int:
            return sum(p.numel() for m in mods for p in m.parameters())

        return {
            "slow": {"arch": "CLIPVisionModel ViT-B/32 (12 layers, width 768)",
                     "input_px": self.streams["third_person_rgb"].shape[0],
                     "params": n(self.vlm)},
            "mid": {"arch": "FiLM ResNet-18 (mrest.models.wrist) + fusion linear",
                    "input_px": self.streams["wrist_rgb"].shape[0],
                    "params": n(self.wrist, self.fuse)},
            "fast": {"arch": "linear 10->256 + MLP 512-512-4",
                     "params": n(self.ft_embed, self.head)},
        }

    def stage_forward(self, stage: str, inputs: StageInputs) -> torch.Tensor:
        if stage == "slow":
            img = _image(inputs.streams["third_person_rgb"])  # (1, 3, S, S)
            return self.vlm(pixel_values=img).last_hidden_state  # (1, 50, 768)
        if stage == "mid":
            fmap = self.wrist(_image(inputs.streams["wrist_rgb"]), self.text)  # (1, 512, 7, 7)
            slow = inputs.upstream["slow"]
            cls = slow[:, 0] if slow is not None else torch.zeros(1, 768)  # (1, 768)
            return self.fuse(torch.cat([fmap.mean((2, 3)), cls], dim=-1))  # (1, 256)
        if stage == "fast":
            x = torch.cat([inputs.streams["force_torque"][:, -1],
                           inputs.streams["proprio"][:, -1]], dim=-1)  # (1, 10)
            mid = inputs.upstream["mid"]
            mid = mid if mid is not None else torch.zeros(1, 256)
            return self.head(torch.cat([self.ft_embed(x), mid], dim=-1))  # (1, 4)
        raise KeyError(stage)


def _robot(policy: StagedPolicy):
    from mrest.runtime.robots.replay import ReplayRobot

    rng = np.random.default_rng(0)
    frames = {
        s: (rng.integers(0, 256, (4, *sp.shape), dtype=np.uint8) if sp.dtype == "uint8"
            else rng.standard_normal((50, *sp.shape)).astype(np.float32) * 0.1)
        for s, sp in policy.streams.items()
    }
    return ReplayRobot.periodic(policy.streams, frames)


def _warmup(policy: StagedPolicy, iters: int) -> None:
    """First forward passes allocate and pick kernels: run them outside both timed modes."""
    from mrest.runtime.stepper import PolicyStepper

    stepper = PolicyStepper(policy, policy.streams)
    for name, buf in stepper.streams.items():
        stepper.observe(name, 0, np.zeros(buf.spec.shape, buf.spec.dtype))
    for k in range(iters):
        for st in policy.stages:
            stepper.run_tick(st.name, k)


def precision_config(cfg: BenchConfig) -> PrecisionConfig:
    return PrecisionConfig(cfg.precision, channels_last=cfg.channels_last)


def run_multirate(policy: StagedPolicy, cfg: BenchConfig) -> dict[str, Any]:
    from mrest.runtime.executor import Executor, ExecutorConfig
    from mrest.runtime.watchdog import WatchdogConfig

    # Deadline misses are measured here, not acted on: a benchmark must not stop at a trip.
    wd = WatchdogConfig(max_consecutive_misses=10**9, stale_periods=1e6)
    ex = Executor(policy, _robot(policy),
                  ExecutorConfig(intra_op_threads=cfg.intra_op_threads, watchdog=wd,
                                 background_nice=cfg.background_nice,
                                 action_rt_priority=cfg.action_rt_priority,
                                 precision=precision_config(cfg),
                                 gil_switch_interval_s=cfg.gil_switch_interval_s))
    res = ex.run(cfg.duration_s)
    return res.summary(per_action=False)


def run_sync(policy: StagedPolicy, cfg: BenchConfig) -> dict[str, Any]:
    """Every model every tick, back to back, on the latest samples."""
    from mrest.runtime.buffers import StageOutput
    from mrest.runtime.clock import WallClock
    from mrest.runtime.stepper import PolicyStepper

    robot = _robot(policy)
    stepper = PolicyStepper(policy, policy.streams)
    clock = WallClock()
    threads = cfg.sync_threads or os.cpu_count() or 1
    result: dict[str, Any] = {}

    def loop() -> None:
        torch.set_num_threads(threads)
        robot.start(clock, stepper.observe)
        time.sleep(0.1)
        t0 = clock.now_ns()
        end = t0 + round(cfg.duration_s * 1e9)
        periods: list[int] = []
        k = 0
        while (t_loop := clock.now_ns()) < end:
            with torch.inference_mode():
                for st in policy.stages:
                    t = clock.now_ns()  # each model reads the newest samples when it runs
                    r = stepper.read_inputs(st, t)
                    value = policy.stage_forward(st.name, r.inputs)
                    stepper.outputs[st.name].publish(StageOutput(k, t, t, value, {}))
            periods.append(clock.now_ns() - t_loop)
            k += 1
        robot.stop()
        result.update(iterations=k, seconds=(clock.now_ns() - t0) / 1e9,
                      period_ms_p50=float(np.percentile(periods, 50) / 1e6) if periods else None,
                      intra_op_threads=threads, rt_priority=0)

    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(cfg.gil_switch_interval_s)  # as in the multi-rate mode
    try:
        th = threading.Thread(target=loop, name="sync-loop")
        th.start()
        th.join()
    finally:
        sys.setswitchinterval(old_switch)
    result["hz"] = result["iterations"] / result["seconds"]
    return result


def run_benchmark(cfg: BenchConfig) -> dict[str, Any]:
    torch.manual_seed(0)
    load_before = os.getloadavg()
    bench_policy = BenchPolicy(cfg)
    torch.set_num_threads(cfg.intra_op_threads)
    policy = with_precision(bench_policy, precision_config(cfg))  # one wrapper, both modes
    _warmup(policy, cfg.warmup_iters)
    multi = run_multirate(policy, cfg)
    sync = run_sync(policy, cfg)
    bf16 = cpu_bf16_support()
    st = multi["stages"]
    out: dict[str, Any] = {
        "fast_hz": st["fast"]["achieved_hz"],
        "mid_hz": st["mid"]["achieved_hz"],
        "slow_hz": st["slow"]["achieved_hz"],
        "fast_lateness_ms": st["fast"]["lateness_ms"],
        "sync_hz": sync["hz"],
        "ratio": st["fast"]["achieved_hz"] / sync["hz"],
        "precision": policy.config.precision,
        "precision_requested": cfg.precision,
        "native_bf16": bf16["native_bf16"],
        "cpu_model": bf16["cpu_model"],
        "precision_detail": policy.describe(),
        "gil_switch_interval_s": cfg.gil_switch_interval_s,
        "action_rt_priority": cfg.action_rt_priority,
        "runtime_settings": multi["settings"],
        "model_sizes": bench_policy.sizes(),
        "weights": "random initialisation of the paper-sized architectures: timing only",
        "targets": {"fast_hz": cfg.fast_hz, "mid_hz": cfg.mid_hz, "slow_hz": cfg.slow_hz,
                    "fast_lateness_p99_ms": 1.0},
        "stages": st,
        "action_staleness_ms": multi["action_staleness_ms"],
        "sync": sync,
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "torch": torch.__version__, "cpu_bf16": bf16,
                    "loadavg_before": load_before,
                    "loadavg_after": os.getloadavg()},
    }
    out["meets_targets"] = bool(
        out["fast_hz"] >= 0.99 * cfg.fast_hz and out["fast_lateness_ms"]["p99"] <= 1.0
        and out["slow_hz"] >= 0.99 * cfg.slow_hz and out["mid_hz"] >= 0.99 * cfg.mid_hz)
    return out
