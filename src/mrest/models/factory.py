"""Build a policy from a config, a dataset's stream specs and its suite metadata."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from mrest.configs import Config, VLMConfig
from mrest.models.policy import MResTPolicy
from mrest.models.vlm import VLMBackbone, build_backbone
from mrest.streams import StageSpec, StreamKind, StreamSpec, TargetLead

DEFAULT_STAGES = (
    StageSpec("slow", 5.0, ("third_person_rgb",)),
    StageSpec("mid", 20.0, ("wrist_rgb",), ("slow",)),
    StageSpec("fast", 75.0, ("force_torque", "proprio"), ("mid",)),
)
"""The paper's chain over MT-Coarse's stream names; used when a suite declares no stages."""


def resolve_backend(vlm: VLMConfig) -> tuple[str, dict[str, Any]]:
    """(backend name, build kwargs); "auto" = hf-clip if local CLIP weights exist, else mini."""
    backend = vlm.backend
    if backend == "auto":
        from mrest.models.vlm.hf_clip import local_weights_available

        backend = "hf-clip" if local_weights_available(vlm.model, vlm.path) else "mini"
    kwargs: dict[str, Any] = {}
    if backend == "hf-clip":
        kwargs["model"] = vlm.model
    if vlm.path is not None:
        kwargs["path"] = vlm.path
    return backend, kwargs


def build_vlm(vlm: VLMConfig) -> tuple[VLMBackbone, dict[str, Any]]:
    """The backbone and the resolved ``{"backend", "kwargs", "resolved_path"}`` that rebuilds
    it; ``resolved_path`` pins the weights a default (path-less) build picked, so a checkpoint
    still finds them after a newer default build ships."""
    backend, kwargs = resolve_backend(vlm)
    backbone = build_backbone(backend, **kwargs)
    return backbone, {"backend": backend, "kwargs": kwargs,
                      "resolved_path": _resolved_weights_path(backend, kwargs, backbone)}


def _resolved_weights_path(backend: str, kwargs: dict[str, Any], backbone: VLMBackbone
                           ) -> str | None:
    if "path" in kwargs:
        return str(kwargs["path"])
    if backend == "mini":
        try:
            from mrest.pretrain.default_build import ensure_mini_backbone

            return str(ensure_mini_backbone(build_if_missing=False).path)
        except Exception:  # noqa: BLE001 - only a hint for loading
            return None
    return None


def suite_stages(suite: dict[str, Any], streams: dict[str, StreamSpec]) -> tuple[StageSpec, ...]:
    """Stages from the suite metadata (``"stages"``: list of StageSpec dicts), else defaults."""
    raw = suite.get("stages") or suite.get("default_stages")
    if raw:
        return tuple(StageSpec.from_dict(d) for d in raw)
    missing = {s for st in DEFAULT_STAGES for s in st.streams} - set(streams)
    if missing:
        raise ValueError(f"suite {suite.get('name')!r} declares no stages and lacks the default "
                         f"streams {sorted(missing)}; add 'stages' to its metadata")
    return DEFAULT_STAGES


def with_ft_window(stages: tuple[StageSpec, ...], streams: dict[str, StreamSpec], k: int,
                   proprio_k: int = 1) -> tuple[StageSpec, ...]:
    """Make the last stage read the last ``k`` samples of its force-torque stream(s) and the
    last ``proprio_k`` of its proprioception."""
    want = {StreamKind.FORCE_TORQUE: k, StreamKind.PROPRIO: proprio_k}
    fast = stages[-1]
    hist = dict(fast.history)
    for s in fast.streams:
        n = want.get(streams[s].kind, 1)
        if n > 1:
            hist[s] = n
    if hist == dict(fast.history):
        return stages
    return (*stages[:-1], replace(fast, history=hist))


def build_policy(cfg: Config, streams: dict[str, StreamSpec], stages: tuple[StageSpec, ...],
                 backbone: VLMBackbone | None = None,
                 suite: dict[str, Any] | None = None) -> MResTPolicy:
    """The MResT policy for ``streams`` and ``stages`` (ft window from the config applied);
    ``suite`` is the data's suite metadata (the target lead of ``policy.target_relative``)."""
    if backbone is None:
        backbone, _ = build_vlm(cfg.vlm)
    stages = with_ft_window(tuple(stages), streams, cfg.policy.ft_window,
                            cfg.policy.proprio_window)
    return MResTPolicy(cfg.policy, streams, stages, backbone, augment=cfg.augment,
                       finetune_vlm=cfg.vlm.finetune,
                       target_lead=TargetLead.from_suite(suite))
