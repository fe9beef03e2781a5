"""Build a policy from a config, a dataset's stream specs and its suite metadata."""

from __future__ import annotations

from typing import Any

from mrest.configs import Config, VLMConfig
from mrest.models.policy import MResTPolicy
from mrest.models.vlm import VLMBackbone, build_backbone
from mrest.stage_chain import resolve_chain, suite_chain
from mrest.streams import StageSpec, StreamKind, StreamSpec, TargetLead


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
    # a backbone loaded from a directory says which (the mini default build does)
    source = getattr(backbone, "source_dir", None)
    return str(source) if source else None


def policy_stages(cfg: Config, suite: dict[str, Any], streams: dict[str, StreamSpec]
                  ) -> tuple[StageSpec, ...]:
    """The chain a policy trains with: the suite record's chain edited by ``cfg.stages``, with
    the last stage's input windows from ``policy.ft_window`` / ``policy.proprio_window``."""
    st = cfg.stages
    return resolve_chain(suite_chain(suite, streams), streams, rate_hz=st.rate_hz,
                         single_rate_hz=st.single_rate_hz, latency_ms=st.latency_ms,
                         drop_streams=st.drop_streams,
                         windows={StreamKind.FORCE_TORQUE: cfg.policy.ft_window,
                                  StreamKind.PROPRIO: cfg.policy.proprio_window})


def vlm_camera(suite: dict[str, Any] | None, streams: dict[str, StreamSpec]) -> str | None:
    """The stream the frozen VLM reads: the suite chain's first camera (its slow stage's), so
    a chain without it (an ablation) is never mistaken for one whose wrist camera is it."""
    if not suite or not (suite.get("stages") or suite.get("default_stages")):
        return None
    for st in suite_chain(suite, streams):
        rgb = [s for s in st.streams if streams[s].kind == StreamKind.RGB]
        if rgb:
            return rgb[0]
    return None


def build_policy(cfg: Config, streams: dict[str, StreamSpec], stages: tuple[StageSpec, ...],
                 backbone: VLMBackbone | None = None,
                 suite: dict[str, Any] | None = None) -> MResTPolicy:
    """The MResT policy for ``streams`` and ``stages`` (:func:`policy_stages`); ``suite`` is
    the data's suite record (which camera the VLM reads; the target lead of
    ``policy.target_relative``)."""
    if backbone is None:
        backbone, _ = build_vlm(cfg.vlm)
    return MResTPolicy(cfg.policy, streams, tuple(stages), backbone, augment=cfg.augment,
                       finetune_vlm=cfg.vlm.finetune,
                       target_lead=TargetLead.from_suite(suite),
                       vlm_stream=vlm_camera(suite, streams))
