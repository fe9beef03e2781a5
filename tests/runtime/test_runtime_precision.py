"""Stage precision: bf16 slow/mid stages stay close to fp32, publish float32, fast head fp32."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from staged_convnet import StagedConvNet, coarse_like_streams
from torch import nn

from mrest.cli import main
from mrest.runtime.precision import PrecisionConfig, PrecisionPolicy, with_precision
from mrest.runtime.stepper import PolicyStepper

torch.set_num_threads(1)
# bf16 keeps 8 mantissa bits (relative step 2^-8 = 0.4%); a few layers of rounding stay well
# inside 5% of the output's scale, while a wrong cast (e.g. uint8 images, lost scaling) is O(1).
BF16_RTOL = 0.05


def fill(stepper: PolicyStepper, seed: int = 0) -> None:
    """One random sample of every stream at t = 0."""
    rng = np.random.default_rng(seed)
    for name, buf in stepper.streams.items():
        shape, dtype = buf.spec.shape, buf.spec.dtype
        v = (rng.integers(0, 256, shape, dtype=np.uint8) if dtype == "uint8"
             else rng.standard_normal(shape).astype(np.float32))
        stepper.observe(name, 0, v)


def run_chain(policy, specs, instruction: str = "") -> dict[str, torch.Tensor]:
    """Every stage once at tick 0 (tau = 0: each reads its upstream's output) -> stage ->
    published output."""
    stepper = PolicyStepper(policy, specs, instruction=instruction)
    fill(stepper)
    for st in policy.stages:
        stepper.run_tick(st.name, 0)
    return {st.name: stepper.outputs[st.name].newest().value for st in policy.stages}


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-6))


def test_bf16_stages_match_fp32_and_publish_float32() -> None:
    specs = coarse_like_streams()
    ref = StagedConvNet().eval()
    bf16 = with_precision(copy.deepcopy(ref), PrecisionConfig("bf16"), specs)
    assert bf16.managed == ("slow", "mid")
    want, got = run_chain(ref, specs), run_chain(bf16, specs)
    for stage in ("slow", "mid", "fast"):
        assert got[stage].dtype == torch.float32, stage
        assert rel_err(got[stage], want[stage]) < BF16_RTOL, stage
    assert not torch.equal(got["slow"], want["slow"])  # it did run in bf16
    net = bf16.policy
    assert net.slow_net[0].weight.dtype == torch.bfloat16
    assert net.mid_fuse.weight.dtype == torch.bfloat16
    assert net.slow_net[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert all(p.dtype == torch.float32 for p in net.fast_net.parameters())


def test_fp32_with_channels_last_is_the_same_computation() -> None:
    specs = coarse_like_streams()
    ref = StagedConvNet().eval()
    fp32 = with_precision(copy.deepcopy(ref), PrecisionConfig("fp32"), specs)
    want, got = run_chain(ref, specs), run_chain(fp32, specs)
    assert fp32.policy.mid_net[0].weight.is_contiguous(memory_format=torch.channels_last)
    for stage, out in got.items():
        assert out.dtype == torch.float32
        torch.testing.assert_close(out, want[stage], rtol=1e-5, atol=1e-6)


class SharedPolicy(StagedConvNet):
    """The fast stage reuses the mid stage's fusion layer: it must stay fp32 for both."""

    def __init__(self):
        super().__init__()
        self.norm = nn.LayerNorm(self.width)
        self.shift = nn.Parameter(torch.zeros(self.width))  # on the policy itself: stays fp32

    def stage_forward(self, stage, inputs):
        out = super().stage_forward(stage, inputs)
        if stage == "mid":
            return self.norm(out + self.shift)  # bf16 + fp32 = an fp32 sum reaching a norm
        if stage == "fast":
            mid = self._upstream(inputs, "mid", out.shape[0])
            return out + 0.0 * self.mid_fuse(torch.cat([mid, mid], dim=-1)).sum()
        return out


def test_modules_run_by_an_fp32_stage_stay_fp32_and_norms_stay_fp32() -> None:
    specs = coarse_like_streams()
    policy = with_precision(SharedPolicy().eval(), PrecisionConfig("bf16"), specs)
    net = policy.policy
    assert net.mid_fuse.weight.dtype == torch.float32  # shared with the fast stage
    assert net.mid_net[0].weight.dtype == torch.bfloat16
    assert net.norm.weight.dtype == torch.float32
    out = run_chain(policy, specs)
    assert all(v.dtype == torch.float32 for v in out.values())


def test_real_policy_bf16_close_to_fp32(runtime_checkpoint) -> None:
    """The trained MResT policy through the path ``mrest run --precision bf16`` takes."""
    from mrest.checkpoints.store import load_policy

    ckpt, _data, clip = runtime_checkpoint
    ref = load_policy(ckpt, vlm_path=str(clip))
    bf16 = PrecisionPolicy(load_policy(ckpt, vlm_path=str(clip)), PrecisionConfig("bf16"),
                           instruction="pick up the block")
    assert bf16.cast_tensors > 0 and bf16.managed == tuple(s.name for s in ref.stages[:2])
    specs = {s: ref.streams[s] for st in ref.stages for s in st.streams}
    want = run_chain(ref, specs, "pick up the block")
    got = run_chain(bf16, specs, "pick up the block")
    for stage in want:
        assert got[stage].dtype == torch.float32, stage
        assert rel_err(got[stage], want[stage]) < BF16_RTOL, (stage, rel_err(got[stage],
                                                                              want[stage]))
    fast = bf16.policy.head
    assert all(p.dtype == torch.float32 for p in fast.parameters())


def test_unknown_precision_is_refused_clearly(capsys) -> None:
    with pytest.raises(ValueError, match="'fp16'; choose one of auto, fp32, bf16"):
        PrecisionConfig("fp16")
    with pytest.raises(ValueError, match="not stages of the policy"):
        with_precision(StagedConvNet(), PrecisionConfig("bf16", stages=("vlm",)))
    with pytest.raises(SystemExit):
        main(["bench", "runtime", "--precision", "fp16"])
    assert "invalid choice: 'fp16'" in capsys.readouterr().err


def test_a_wrapper_is_reused_only_with_the_same_settings() -> None:
    p = with_precision(StagedConvNet(), PrecisionConfig("bf16"))
    assert with_precision(p, PrecisionConfig("bf16")) is p
    with pytest.raises(ValueError, match="already runs at"):
        with_precision(p, PrecisionConfig("fp32"))


def test_executor_runs_bf16_stages_and_records_the_settings() -> None:
    from mrest.runtime.executor import Executor, ExecutorConfig
    from mrest.runtime.robots.replay import ReplayRobot
    from mrest.runtime.watchdog import WatchdogConfig

    specs = coarse_like_streams()
    rng = np.random.default_rng(0)
    frames = {s: (rng.integers(0, 256, (4, *sp.shape), dtype=np.uint8) if sp.dtype == "uint8"
                  else rng.standard_normal((20, *sp.shape)).astype(np.float32))
              for s, sp in specs.items()}
    robot = ReplayRobot.periodic(specs, frames)
    cfg = ExecutorConfig(precision=PrecisionConfig("bf16"), gil_switch_interval_s=2e-4,
                         action_rt_priority=1,
                         watchdog=WatchdogConfig(startup_grace_s=0.2, stale_periods=100,
                                                 max_consecutive_misses=10**6))
    ex = Executor(StagedConvNet(), robot, cfg)
    res = ex.run(0.8)
    assert res.trip is None, res.trip
    s = res.summary(per_action=False)
    assert s["settings"]["precision"]["stages"] == ["slow", "mid"]
    assert s["settings"]["precision"]["precision"] == "bf16"
    assert s["settings"]["gil_switch_interval_s"] == 2e-4
    # SCHED_FIFO where permitted (CAP_SYS_NICE); refused elsewhere, and then recorded as such
    assert s["settings"]["action_rt_priority"] == 1
    assert isinstance(s["settings"]["action_rt_priority_applied"], bool)
    assert s["stages"]["fast"]["ticks"] > 10 and robot.commands
    assert all(np.isfinite(c.target).all() for c in robot.commands)
    out = ex.stepper.outputs["mid"].newest()
    assert out is not None and out.value.dtype == torch.float32


@pytest.mark.parametrize("flags, want", [({"avx2", "avx512f"}, "fp32"),
                                         ({"avx512f", "avx512_bf16"}, "bf16"),
                                         ({"amx_tile", "amx_bf16"}, "bf16")])
def test_auto_picks_bf16_only_with_native_support_and_says_why(monkeypatch, flags, want):
    import mrest.runtime.precision as prec

    monkeypatch.setattr(prec, "_cpuinfo", lambda: ("Test CPU 9000", set(flags)))
    assert prec.auto_precision("cpu")[0] == want
    wrapped = with_precision(StagedConvNet().eval(), PrecisionConfig("auto"),
                             coarse_like_streams())
    d = wrapped.describe()
    assert (d["precision"], d["requested"], d["cpu_model"]) == (want, "auto", "Test CPU 9000")
    assert set(d["cpu_flags"]) == flags and d["reason"]
    assert with_precision(wrapped, PrecisionConfig("auto")) is wrapped  # asked again: as is
