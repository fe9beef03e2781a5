"""Inference precision of the heavy stages: bf16 inside the stage, float32 at its boundary.

On a CPU with native bf16 (AMX-bf16 or AVX512-bf16: oneDNN runs bf16 matmuls and convolutions
on them) a ViT-B/32 at 224 px takes ~50 ms single-thread in bf16 against ~113 ms in fp32, and
the FiLM ResNet-18 wrist network ~21 ms against ~46 ms (bf16 weights, channels_last). Autocast
alone (fp32 weights) gains much less (~87 ms for the ViT): it re-casts every weight at every
call. So :class:`PrecisionPolicy` wraps a staged policy and, for the slow and mid stages:

* casts the weights of the modules those stages run to bf16, **in place** (normalisation layers
  stay fp32: CPU kernels take bf16 inputs with fp32 parameters, not the other way round, and a
  residual sum promoted to fp32 may reach a norm);
* runs the stage under ``torch.autocast(dtype=bfloat16)``, so float32 tensors the policy makes
  itself (images converted from uint8, cached text embeddings) are cast at each matmul/conv;
* casts the floating upstream outputs it reads to bf16 and the floating tensors it returns back
  to float32 before they are published: buffers, downstream stages and the fast head see fp32.

The fast (action) stage stays fp32 and is called untouched: it is tiny and its latency matters.
``channels_last`` converts the 4-D conv weights of the managed stages to channels_last, which
picks oneDNN's faster convolution layout (the input follows the weight's format); it applies in
fp32 as well (same arithmetic, different summation order).

Which modules a stage runs is observed, not declared: each stage is run once on zero samples
with forward pre-hooks on every submodule. Modules seen in an fp32 stage as well stay fp32;
modules no stage ran stay fp32 (autocast still casts their matmuls). Parameters a stage uses
without calling their module (e.g. a learned "missing" embedding on the policy itself) stay fp32
and are promoted where they meet bf16 values.
"""

from __future__ import annotations

import platform
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mrest.policy_api import StagedPolicy, StageInputs
from mrest.streams import StageSpec, StreamSpec

PRECISIONS: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16}
"""Precision names accepted by the runtime -> the compute dtype of the managed stages."""

_KEEP_FP32 = (nn.LayerNorm, nn.GroupNorm, nn.RMSNorm, nn.modules.batchnorm._NormBase)
"""Module types whose parameters stay float32 at every precision (see module docstring)."""


def check_precision(precision: str) -> str:
    """Return ``precision`` if known, else raise a ValueError that lists the choices."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; choose one of "
                         f"{', '.join(PRECISIONS)}")
    return precision


@dataclass(frozen=True)
class PrecisionConfig:
    """How the heavy stages of a policy compute at inference time."""

    precision: str = "fp32"
    """``"fp32"``, or ``"bf16"``: weights cast to bfloat16, compute under bf16 autocast, outputs
    cast back to float32 before they are published (fast on CPUs with AMX / AVX512-bf16)."""
    stages: tuple[str, ...] | None = None
    """Stages run at ``precision``; None = every stage but the last (the action stage, which
    is tiny and latency-critical, always stays fp32 unless named here)."""
    channels_last: bool = True
    """Store the conv weights of those stages channels_last (faster oneDNN convolutions)."""

    def __post_init__(self) -> None:
        check_precision(self.precision)

    def resolve(self, stages: tuple[StageSpec, ...]) -> tuple[str, ...]:
        """The stage names this config manages, checked against the policy's stages."""
        names = [s.name for s in stages]
        if self.stages is None:
            return tuple(names[:-1])
        unknown = sorted(set(self.stages) - set(names))
        if unknown:
            raise ValueError(f"precision stages {unknown} are not stages of the policy {names}")
        return tuple(n for n in names if n in self.stages)


def cpu_bf16_support() -> dict[str, Any]:
    """What this CPU offers for bf16: the cpuinfo flags and what torch/oneDNN report."""
    flags: set[str] = set()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    try:
        onednn = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        onednn = False
    native = bool({"amx_bf16", "avx512_bf16"} & flags)
    return {"amx_bf16": "amx_bf16" in flags, "avx512_bf16": "avx512_bf16" in flags,
            "native_bf16": native, "onednn_bf16": onednn,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "machine": platform.machine()}


def _map_tensors(value: Any, fn) -> Any:
    """Apply ``fn`` to every tensor in a (nested) tuple / list / dict; other values as is."""
    if isinstance(value, torch.Tensor):
        return fn(value)
    if isinstance(value, tuple):
        return tuple(_map_tensors(v, fn) for v in value)
    if isinstance(value, list):
        return [_map_tensors(v, fn) for v in value]
    if isinstance(value, dict):
        return {k: _map_tensors(v, fn) for k, v in value.items()}
    return value


def _to_fp32(t: torch.Tensor) -> torch.Tensor:
    return t.float() if t.dtype in (torch.bfloat16, torch.float16) else t


def trace_stage_modules(policy: StagedPolicy, stream_specs: Mapping[str, StreamSpec],
                        instruction: str = "") -> dict[str, set[nn.Module]]:
    """stage -> the submodules it calls, from one fp32 tick of every stage on zero samples."""
    from mrest.runtime.stepper import PolicyStepper

    if not isinstance(policy, nn.Module):
        raise TypeError(f"precision settings need a torch.nn.Module policy, got "
                        f"{type(policy).__name__}")
    scratch = PolicyStepper(policy, stream_specs, tuple(policy.stages), instruction)
    for name, buf in scratch.streams.items():
        scratch.observe(name, 0, np.zeros(buf.spec.shape, buf.spec.dtype))
    seen: dict[str, set[nn.Module]] = {s.name: set() for s in policy.stages}
    current: list[str] = []

    def hook(module: nn.Module, _args: Any) -> None:
        seen[current[-1]].add(module)

    handles = [m.register_forward_pre_hook(hook) for m in policy.modules()]
    try:
        for st in policy.stages:
            current.append(st.name)
            scratch.run_tick(st.name, 0)
    finally:
        for h in handles:
            h.remove()
    return seen


def _cast_module(module: nn.Module, dtype: torch.dtype, channels_last: bool) -> int:
    """Cast the module's own floating parameters and buffers (not its children's); returns how
    many tensors changed."""
    n = 0
    cast = dtype != torch.float32 and not isinstance(module, _KEEP_FP32)
    for p in module.parameters(recurse=False):
        if cast and p.is_floating_point():
            p.data = p.data.to(dtype)
            n += 1
    for name, b in list(module._buffers.items()):
        if cast and b is not None and b.is_floating_point():
            module._buffers[name] = b.to(dtype)
            n += 1
    if channels_last and isinstance(module, nn.Conv2d):
        module.weight.data = module.weight.data.contiguous(memory_format=torch.channels_last)
        n += 1
    return n


class PrecisionPolicy:
    """A :class:`~mrest.policy_api.StagedPolicy` running some stages at another precision.

    Built once per policy (it casts the wrapped policy's weights in place): use the wrapper,
    not the original object, afterwards. See the module docstring for what it does.
    """

    def __init__(self, policy: StagedPolicy, config: PrecisionConfig,
                 stream_specs: Mapping[str, StreamSpec] | None = None, instruction: str = ""):
        self.policy = policy
        self.config = config
        self.stages = tuple(policy.stages)
        self.streams = policy.streams
        self.managed = config.resolve(self.stages)
        self.dtype = PRECISIONS[config.precision]
        self.cast_tensors = 0
        self._device_type = "cpu"
        lower = self.dtype != torch.float32
        if self.managed and lower and not isinstance(policy, nn.Module):
            raise TypeError(f"precision {config.precision!r} needs a torch.nn.Module policy, "
                            f"got {type(policy).__name__}")
        # channels_last alone is an optimisation: a policy that is not a Module just runs as is
        if self.managed and (lower or config.channels_last) and isinstance(policy, nn.Module):
            self._apply(trace_stage_modules(policy, stream_specs or policy.streams,
                                            instruction))

    def _apply(self, seen: dict[str, set[nn.Module]]) -> None:
        unmanaged: set[nn.Module] = set()
        for stage, mods in seen.items():
            if stage not in self.managed:
                unmanaged |= mods
        managed = {m for s in self.managed for m in seen[s]} - unmanaged
        for m in managed:
            self.cast_tensors += _cast_module(m, self.dtype, self.config.channels_last)
        self._device_type = next((p.device.type for m in managed
                                  for p in m.parameters(recurse=False)), "cpu")

    def reset(self) -> None:
        self.policy.reset()

    def stage_forward(self, stage: str, inputs: StageInputs) -> Any:
        if stage not in self.managed or self.dtype == torch.float32:
            return self.policy.stage_forward(stage, inputs)
        dtype = self.dtype

        def down(t: torch.Tensor) -> torch.Tensor:
            return t.to(dtype) if t.is_floating_point() else t

        inputs = replace(inputs, upstream={k: _map_tensors(v, down)
                                           for k, v in inputs.upstream.items()})
        with torch.autocast(self._device_type, dtype=dtype):
            out = self.policy.stage_forward(stage, inputs)
        return _map_tensors(out, _to_fp32)

    def describe(self) -> dict[str, Any]:
        """JSON-able: the settings and what they did (for metrics and benchmark output)."""
        return {**{f.name: getattr(self.config, f.name) for f in fields(self.config)},
                "stages": list(self.managed), "tensors_changed": self.cast_tensors}


def with_precision(policy: StagedPolicy, config: PrecisionConfig,
                   stream_specs: Mapping[str, StreamSpec] | None = None,
                   instruction: str = "") -> PrecisionPolicy:
    """Wrap ``policy`` (see :class:`PrecisionPolicy`); a wrapper with the same config is
    returned as is, so the benchmark and the executor can both ask for it."""
    if isinstance(policy, PrecisionPolicy):
        if policy.config != config:
            raise ValueError(f"policy already runs at {policy.config}, asked for {config}")
        return policy
    return PrecisionPolicy(policy, config, stream_specs, instruction)
