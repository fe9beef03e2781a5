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

``precision="auto"`` (the default of ``mrest run`` and ``mrest bench runtime``) picks bf16 only
where the hardware computes it natively -- a CPU with the ``amx_bf16`` or ``avx512_bf16`` flag,
or a CUDA device that supports bf16 -- and fp32 elsewhere: without them bf16 is emulated and
slower than fp32 (on a Xeon with AVX-512 but neither flag a ViT-B/32 at 224 px took 603 ms in
bf16 against 243 ms in fp32 on one core). The choice, why, the CPU model and its relevant
flags are in :meth:`PrecisionPolicy.describe` (the run metrics' ``settings.precision``).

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
"""Concrete precision names -> the compute dtype of the managed stages."""
PRECISION_CHOICES: tuple[str, ...] = ("auto", *PRECISIONS)
"""What the runtime accepts: a concrete precision or ``"auto"`` (see :func:`auto_precision`)."""
CPU_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile",
             "amx_bf16", "amx_int8")
"""The cpuinfo flags that decide how fast bf16 (and int8) matmuls run; recorded in metrics."""

_KEEP_FP32 = (nn.LayerNorm, nn.GroupNorm, nn.RMSNorm, nn.modules.batchnorm._NormBase)
"""Module types whose parameters stay float32 at every precision (see module docstring)."""


def check_precision(precision: str) -> str:
    """Return ``precision`` if known, else raise a ValueError that lists the choices."""
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"unknown precision {precision!r}; choose one of "
                         f"{', '.join(PRECISION_CHOICES)}")
    return precision


@dataclass(frozen=True)
class PrecisionConfig:
    """How the heavy stages of a policy compute at inference time."""

    precision: str = "fp32"
    """``"fp32"``, or ``"bf16"``: weights cast to bfloat16, compute under bf16 autocast, outputs
    cast back to float32 before they are published (fast on CPUs with AMX / AVX512-bf16), or
    ``"auto"``: bf16 where the hardware computes it natively, else fp32
    (:func:`auto_precision`)."""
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


def _cpuinfo() -> tuple[str, set[str]]:
    """(CPU model name, flags) of the first processor in /proc/cpuinfo (Linux)."""
    model, flags = "", set()
    cpuinfo = Path("/proc/cpuinfo")
    try:
        lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    except OSError:
        lines = []
    for line in lines:
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
        if model and flags:
            break
    return model or platform.processor() or platform.machine(), flags


def cpu_model() -> str:
    """This machine's CPU model name (recorded beside every measured figure)."""
    return _cpuinfo()[0]


def cpu_bf16_support() -> dict[str, Any]:
    """What this CPU offers for bf16: its model, the cpuinfo flags that matter and what
    torch/oneDNN report."""
    model, flags = _cpuinfo()
    try:
        onednn = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        onednn = False
    native = bool({"amx_bf16", "avx512_bf16"} & flags)
    return {"amx_bf16": "amx_bf16" in flags, "avx512_bf16": "avx512_bf16" in flags,
            "native_bf16": native, "onednn_bf16": onednn,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "machine": platform.machine(), "cpu_model": model,
            "cpu_flags": [f for f in CPU_FLAGS if f in flags]}


def auto_precision(device_type: str = "cpu") -> tuple[str, str]:
    """(``"bf16"`` or ``"fp32"``, why) for a policy on ``device_type``: bf16 only where it is
    computed natively -- a CUDA device with bf16 support, or a CPU with ``amx_bf16`` or
    ``avx512_bf16`` -- since emulated bf16 is slower than fp32 (module docstring)."""
    if device_type == "cuda":
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
            return "bf16", "the CUDA device supports bf16"
        return "fp32", "the CUDA device does not support bf16"
    info = cpu_bf16_support()
    if info["native_bf16"]:
        have = [f for f in ("amx_bf16", "avx512_bf16") if info[f]]
        return "bf16", f"the CPU computes bf16 natively ({', '.join(have)})"
    return "fp32", ("the CPU has neither amx_bf16 nor avx512_bf16: bf16 would be emulated, "
                    "slower than fp32")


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
        self.requested = config
        """The config as asked for (``precision`` may be ``"auto"``); :attr:`config` is what
        runs."""
        self.reason = "asked for"
        if config.precision == "auto":
            device = next((p.device.type for p in policy.parameters()), "cpu") if isinstance(
                policy, nn.Module) else "cpu"
            chosen, self.reason = auto_precision(device)
            config = replace(config, precision=chosen)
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

    @property
    def chunk_blend(self) -> Any:
        """The wrapped policy's action-chunk blending (None when it returns actions)."""
        return getattr(self.policy, "chunk_blend", None)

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
        cpu = cpu_bf16_support()
        return {**{f.name: getattr(self.config, f.name) for f in fields(self.config)},
                "requested": self.requested.precision, "reason": self.reason,
                "cpu_model": cpu["cpu_model"], "cpu_flags": cpu["cpu_flags"],
                "native_bf16": cpu["native_bf16"],
                "stages": list(self.managed), "tensors_changed": self.cast_tensors}


def with_precision(policy: StagedPolicy, config: PrecisionConfig,
                   stream_specs: Mapping[str, StreamSpec] | None = None,
                   instruction: str = "") -> PrecisionPolicy:
    """Wrap ``policy`` (see :class:`PrecisionPolicy`); a wrapper with the same config is
    returned as is, so the benchmark and the executor can both ask for it."""
    if isinstance(policy, PrecisionPolicy):
        if config not in (policy.config, policy.requested):
            raise ValueError(f"policy already runs at {policy.config}, asked for {config}")
        return policy
    return PrecisionPolicy(policy, config, stream_specs, instruction)
