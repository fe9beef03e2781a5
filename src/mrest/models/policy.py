"""The MResT policy: three stages over streams at different spatial and temporal resolutions.

    slow (e.g. 5 Hz)   third-person RGB -> frozen VLM tokens (B, L, N, D)
                       -> trainable FiLM(text) + projection per layer, summed -> (B, N, W)
    mid  (e.g. 20 Hz)  wrist RGB -> FiLM ResNet-18 -> (B, Nw, W) tokens;
                       two cross-attending camera transformers over (slow tokens, wrist tokens)
                       -> two CLS vectors (B, 2, W)
    fast (e.g. 75 Hz)  force-torque + proprio (windowed) -> linear (B, W);
                       concat with the two CLS (B, 3W) -> MLP -> action in env units

Stream names come from the stage specs, never from constants, and the parts run where the chain
puts their inputs (:func:`stage_roles`): a chain without the wrist camera runs the camera
transformers in the VLM's stage with a learned constant for the wrist tokens, one without the
third-person camera feeds them a learned constant for its tokens, one without force-torque
embeds proprio alone, and a chain whose stages all tick at one rate is the single-rate
baseline. Missing inputs (mask True) are replaced by learned "missing" embeddings. The
normaliser lives inside (``self.normalizer``). Training, evaluation and the runtime call the
same per-stage code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mrest.chunks import ChunkBlend
from mrest.configs import AugmentConfig, PolicyConfig
from mrest.data import augment as aug
from mrest.models.film import FiLM
from mrest.models.fusion import CameraFusion
from mrest.models.head import ActionHead, VectorEmbed
from mrest.models.keypoint import (
    KeypointHead,
    TargetToken,
    masked_mean,
    pool_patches,
    pooled_token_count,
)
from mrest.models.normalize import Normalizer
from mrest.models.vlm.base import VLMBackbone
from mrest.models.wrist import WristEncoder
from mrest.policy_api import StageInputs
from mrest.streams import StageSpec, StreamKind, StreamSpec, TargetLead, validate_stages

WRIST_MEAN, WRIST_STD = 0.5, 0.25
WRIST_OFFSET_SCALE_M = 0.05
"""Unit (m) of the wrist offset output: it predicts (object - TCP) / this."""


@dataclass
class TrainBatch:
    """A rate-aware training batch: for every stage, the distinct ticks its rows need.

    Grouping means each wrist frame passes the CNN once per group of control ticks that share
    its tick, and each third-person tick's tokens are computed (or read from the cache) once.
    The last stage has one row per control tick; every other stage one row per distinct tick
    of it among them; ``rows`` maps each stage's rows to its upstream stage's rows.
    """

    inputs: dict[str, StageInputs]
    """stage -> its B_stage distinct ticks; ``upstream_missing[up]`` (B_stage,) says where no
    output of the upstream stage existed yet."""
    rows: dict[str, torch.Tensor]
    """stage with an upstream -> (B_stage,) long: the upstream row each of its rows reads (any
    valid row where missing)."""
    action: torch.Tensor
    """(Bf, A) float32 action labels in env units; (Bf, H, A) for a chunking policy."""
    action_valid: torch.Tensor | None = None
    """(Bf, H) bool: chunk labels inside their episode (None = all)."""
    vlm_features: torch.Tensor | None = None
    """(Bv, L, N, D) cached frozen VLM features of the VLM stage's rows, chosen crop (None =
    compute them)."""
    keypoints: torch.Tensor | None = None
    """(Bv, K, 2) world (x, y) labels of the keypoint queries per VLM-stage row (metres)."""
    keypoint_valid: torch.Tensor | None = None
    """(Bv, K) bool: which labels hold at that row's image time."""
    wrist_offset: torch.Tensor | None = None
    """(Bw, 2) named object minus TCP, world (x, y) metres, per wrist-stage row's image."""
    wrist_offset_valid: torch.Tensor | None = None
    """(Bw,) bool: which wrist offset labels hold."""
    scenes: Any = None
    """Static scenes for the keypoint loss (``mrest.train.keypoint_scenes.SceneBatch``)."""


class SlowAdapter(nn.Module):
    """Per-layer projection + FiLM(text) of frozen VLM tokens, summed (as CLIPSeg combines)."""

    def __init__(self, layers: int, vlm_width: int, text_dim: int, tokens: int, width: int):
        super().__init__()
        self.proj = nn.ModuleList(nn.Linear(vlm_width, width) for _ in range(layers))
        self.film = nn.ModuleList(FiLM(text_dim, width) for _ in range(layers))
        self.pos = nn.Parameter(torch.randn(1, tokens, width) * 0.02)
        self.norm = nn.LayerNorm(width)

    def forward(self, feats: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """feats: (B, L, N, D); text: (B, T) -> (B, N, W)."""
        out = 0.0
        for i, (proj, film) in enumerate(zip(self.proj, self.film, strict=True)):
            out = out + film(proj(feats[:, i]), text)
        return self.norm(out + self.pos)


def continuous_loss(pred: torch.Tensor, target: torch.Tensor, kind: str
                    ) -> tuple[str, torch.Tensor]:
    """("loss_mse" | "loss_l1" | "loss_huber", the mean loss) of ``train.action_loss``."""
    if kind == "l1":
        return "loss_l1", F.l1_loss(pred, target)
    if kind == "huber":
        return "loss_huber", F.huber_loss(pred, target, delta=1.0)
    if kind == "mse":
        return "loss_mse", F.mse_loss(pred, target)
    raise ValueError(f"unknown action loss {kind!r}")


def _last(x: torch.Tensor) -> torch.Tensor:
    """(B, window, ...) -> (B, ...): the latest sample of a window."""
    return x[:, -1]


@dataclass(frozen=True)
class StageRoles:
    """Which stage of a chain runs which part of MResT (None = the chain has no such input)."""

    vlm_stream: str | None
    """Third-person camera, read by the frozen VLM."""
    wrist_stream: str | None
    """Wrist camera, read by the FiLM ResNet."""
    vlm_stage: str | None
    """Stage that runs the VLM and its adapter (the paper's slow stage)."""
    wrist_stage: str | None
    """Stage that runs the wrist CNN (the paper's mid stage)."""
    fusion_stage: str | None
    """Stage that runs the camera transformers: the wrist stage, else the VLM stage."""
    head_stage: str
    """The last stage: vector streams and the action head."""


def stage_roles(stages: tuple[StageSpec, ...], streams: dict[str, StreamSpec],
                vlm_stream: str | None = None) -> StageRoles:
    """Assign MResT's parts to the stages of a linear chain by the streams they read.

    A chain reads at most two cameras, each stage at most one; ``vlm_stream`` names the VLM's
    (default: the first camera of the chain when it reads two, or its only one)."""
    for i, st in enumerate(stages):
        want = () if i == 0 else (stages[i - 1].name,)
        if tuple(st.upstream) != want:
            raise ValueError(f"MResT needs a linear chain: stage {st.name!r} must read "
                             f"{list(want) or 'no upstream stage'}, got {list(st.upstream)}")
    cams = [(st.name, s) for st in stages for s in st.streams
            if streams[s].kind == StreamKind.RGB]
    per_stage = [n for n in {n for n, _ in cams} if sum(1 for m, _ in cams if m == n) > 1]
    if len(cams) > 2 or per_stage:
        raise ValueError(f"MResT reads at most two cameras, one per stage; the chain reads "
                         f"{[s for _, s in cams]}")
    names = [s for _, s in cams]
    if vlm_stream is None or vlm_stream not in streams:
        vlm_stream = names[0] if names else None
    tp = vlm_stream if vlm_stream in names else None
    wrist = next((s for s in names if s != tp), None)
    where = {s: n for n, s in cams}
    vlm_stage, wrist_stage = where.get(tp) if tp else None, where.get(wrist) if wrist else None
    order = [s.name for s in stages]
    if vlm_stage and wrist_stage and order.index(vlm_stage) > order.index(wrist_stage):
        raise ValueError(f"the VLM camera {tp!r} must be read no later than the wrist camera "
                         f"{wrist!r} (stages {vlm_stage!r}, {wrist_stage!r})")
    roles = StageRoles(tp, wrist, vlm_stage, wrist_stage, wrist_stage or vlm_stage,
                       stages[-1].name)
    idle = [n for n in order if n not in (roles.vlm_stage, roles.fusion_stage, roles.head_stage)]
    if idle:
        raise ValueError(f"stages {idle} read no camera and do not act: nothing to run there")
    return roles


class MResTPolicy(nn.Module):
    """Implements :class:`mrest.policy_api.StagedPolicy`; see the module docstring."""

    def __init__(self, cfg: PolicyConfig, streams: dict[str, StreamSpec],
                 stages: tuple[StageSpec, ...], backbone: VLMBackbone,
                 augment: AugmentConfig | None = None, finetune_vlm: bool = False,
                 action_stream: str | None = None, target_lead: TargetLead | None = None,
                 vlm_stream: str | None = None):
        """``target_lead``: where the suite's proprio carries the commanded target's lead
        (needed by ``cfg.target_relative``; the training data's suite metadata has it).
        ``vlm_stream``: the camera the frozen VLM reads (:func:`stage_roles`; the factory takes
        it from the suite record, so that a chain without it is told apart)."""
        super().__init__()
        validate_stages(stages, streams)
        self.cfg = cfg
        self.aug_cfg = augment or AugmentConfig(enabled=False)
        self.stages = tuple(stages)
        self.streams = dict(streams)
        self.finetune_vlm = bool(finetune_vlm)
        self.roles = roles = stage_roles(self.stages, self.streams, vlm_stream)
        self._upstream: dict[str, str | None] = {
            s.name: (s.upstream[0] if s.upstream else None) for s in self.stages}
        """stage -> the one stage it reads (linear chain; None for the first)."""
        self.tp_stream, self.wrist_stream = roles.vlm_stream, roles.wrist_stream
        self.vlm_stage, self.wrist_stage = roles.vlm_stage, roles.wrist_stage
        self.fusion_stage, self.head_stage = roles.fusion_stage, roles.head_stage
        fast = self.stages[-1]
        self.vector_streams = tuple(s for s in fast.streams
                                    if self.streams[s].kind != StreamKind.RGB)
        if not self.vector_streams:
            raise ValueError(f"last stage {fast.name!r} reads no vector streams")
        if action_stream is None:
            acts = [s.name for s in self.streams.values() if s.kind == StreamKind.ACTION]
            if len(acts) != 1:
                raise ValueError(f"need exactly one action stream, found {acts}")
            action_stream = acts[0]
        self.action_stream = action_stream
        self.action_dim = int(self.streams[action_stream].shape[0])
        if cfg.action_chunk < 1:
            raise ValueError(f"policy.action_chunk must be >= 1, got {cfg.action_chunk}")
        self.horizon = int(cfg.action_chunk)
        self.target_lead = target_lead if cfg.target_relative else None
        if cfg.target_relative:
            if target_lead is None:
                raise ValueError("policy.target_relative needs a suite that records where its "
                                 "proprio carries the commanded target's lead "
                                 "(suite metadata 'target_lead'); this one does not")
            if target_lead.stream not in fast.streams:
                raise ValueError(f"policy.target_relative: the fast stage does not read "
                                 f"{target_lead.stream!r}, which carries the lead")
            if self.horizon > 1:
                raise ValueError("policy.target_relative works with single actions "
                                 "(policy.action_chunk=1): a chunk's later entries would need "
                                 "leads not observed yet")

        w = cfg.width
        self.backbone = backbone
        if self.finetune_vlm:  # backends load frozen (mini does): finetuning trains them
            backbone.requires_grad_(True)
        else:
            backbone.freeze()
        self.tp_size = int(cfg.image_size or backbone.image_size)
        self.tp_geom = aug.CropGeometry.for_size(self.tp_size, self.aug_cfg.resize_ratio,
                                                 self.aug_cfg.shift_ratio)
        self.tp_offsets = self.tp_geom.grid_offsets(self.aug_cfg.third_person_offsets)
        self.wrist_geom = aug.CropGeometry.for_size(cfg.wrist_image_size,
                                                    self.aug_cfg.resize_ratio,
                                                    self.aug_cfg.shift_ratio)
        self.jitter = aug.JitterParams(p=self.aug_cfg.jitter_p,
                                       brightness=self.aug_cfg.brightness,
                                       contrast=self.aug_cfg.contrast,
                                       saturation=self.aug_cfg.saturation, hue=self.aug_cfg.hue,
                                       grayscale_p=self.aug_cfg.grayscale_p)

        self.notes: list[str] = []
        """What this chain turned off (e.g. keypoint tokens without a third-person camera)."""
        # without the third-person camera the backbone still embeds the instruction (FiLM)
        self.slow_adapter = (SlowAdapter(len(backbone.layers), backbone.width,
                                         backbone.text_dim, backbone.num_tokens, w)
                             if self.tp_stream else None)
        if cfg.goal_token and not cfg.target_token:
            raise ValueError("policy.goal_token needs policy.target_token (the goal is query 1)")
        self.n_keypoints = (1 + int(cfg.goal_token)) if cfg.target_token else 0
        if self.n_keypoints and self.tp_stream is None:
            self.notes.append("policy.target_token/goal_token off: the chain reads no "
                              "third-person camera")
            self.n_keypoints = 0
        self.grounding_prior = bool(cfg.grounding_prior)
        self.target = (TargetToken(backbone.num_tokens, w, self.n_keypoints)
                       if self.n_keypoints else None)
        self.keypoint_head = KeypointHead(w, self.n_keypoints) if self.n_keypoints else None
        # the wrist view's estimate of where the named object is relative to the hand
        self.wrist_offset = (nn.Linear(w, 2) if cfg.wrist_keypoint and self.wrist_stream
                             else None)
        if cfg.wrist_keypoint and self.wrist_stream is None:
            self.notes.append("policy.wrist_keypoint off: the chain reads no wrist camera")
        self.fusion_token_pool = int(cfg.fusion_token_pool)
        n_slow = (pooled_token_count(backbone.num_tokens, self.fusion_token_pool)
                  + self.n_keypoints if self.tp_stream else 1)
        self.slow_missing = nn.Parameter(torch.randn(1, n_slow, w) * 0.02)
        self.wrist = (WristEncoder(backbone.text_dim, w, cfg.wrist_image_size, cfg.wrist_widths,
                                   cfg.wrist_blocks, cfg.wrist_stem_pool)
                      if self.wrist_stream else None)
        n_wrist = self.wrist.num_tokens if self.wrist is not None else 1
        self.wrist_missing = nn.Parameter(torch.randn(1, n_wrist, w) * 0.02)
        self.fusion = CameraFusion(w, cfg.fusion_layers, cfg.heads, cfg.ff_dim, cfg.dropout)
        self.mid_tokens = 2 + self.n_keypoints
        self.mid_missing = nn.Parameter(torch.randn(1, self.mid_tokens, w) * 0.02)

        self.vector_dims = self._vector_dims(cfg)
        dims = {s: len(d) for s, d in self.vector_dims.items()}
        in_dim = sum(fast.window(s) * d for s, d in dims.items())
        self.vector_embed = VectorEmbed(in_dim, w)
        self.fast_text = nn.Linear(backbone.text_dim, w) if cfg.fast_text else None
        self.vector_missing = nn.ParameterDict(
            {s: nn.Parameter(torch.zeros(d)) for s, d in dims.items()})
        # with keypoints the head also reads their world (x, y) as numbers: moving toward a
        # point is then nearly linear in (keypoint, proprio) instead of buried in a token
        self.head = ActionHead((self.mid_tokens + 1) * w + 2 * self.n_keypoints
                               + (2 if self.wrist_offset is not None else 0),
                               self.horizon * self.action_dim, cfg.head_hidden, cfg.head_layers)
        self.normalizer = Normalizer({**dims, action_stream: self.action_dim})
        self._text_cache: dict[str, torch.Tensor] = {}
        self.gripper_loss_weight = 1.0
        """Weight of the discrete-gripper BCE term in :meth:`bc_loss`."""
        self.action_loss = "mse"
        """Loss on the continuous action dimensions in :meth:`bc_loss`: "mse", "l1" or
        "huber"."""
        self.keypoint_loss_weight = 0.0
        """Weight of the auxiliary keypoint loss in :meth:`forward` (needs labels)."""

    # ------------------------------------------------------------------ plumbing
    def _vector_dims(self, cfg: PolicyConfig) -> dict[str, list[int]]:
        """stream -> the flattened dims of it the fast stage reads (``proprio_dims``)."""
        out = {}
        for s in self.vector_streams:
            n = int(np.prod(self.streams[s].shape))
            pick = list(range(n))
            if self.target_lead is not None and s == self.target_lead.stream:
                # the network must not see the lead it is asked to add a move to
                pick = [d for d in pick if d not in self.target_lead.index]
            if cfg.proprio_dims is not None and self.streams[s].kind == StreamKind.PROPRIO:
                pick = list(cfg.proprio_dims)
                if not pick or len(set(pick)) != len(pick) or not all(0 <= d < n for d in pick):
                    raise ValueError(f"policy.proprio_dims {cfg.proprio_dims}: need distinct "
                                     f"dims of stream {s!r}, which has {n}")
            out[s] = pick
        return out

    def _read_dims(self, stream: str, x: np.ndarray | torch.Tensor) -> Any:
        """(..., d_stream) -> (..., d_read): the dims of a vector stream the policy reads."""
        pick = self.vector_dims[stream]
        return x if len(pick) == x.shape[-1] and pick == list(range(len(pick))) else \
            x[..., pick]

    def fit_normalizer(self, samples: dict[str, np.ndarray], action: str) -> None:
        """Fit the normaliser on ``stream -> (N, d)`` samples of the full streams."""
        self.normalizer.fit({s: (self._read_dims(s, x) if s in self.vector_dims else x)
                             for s, x in samples.items()}, action=action)

    @property
    def chunk_blend(self) -> ChunkBlend | None:
        """How the fast stage's chunks become actions (None without chunking); read by
        ``PolicyStepper`` after the normaliser is fitted (the gripper's values come from it)."""
        if self.horizon == 1:
            return None
        gi = self.normalizer.discrete_gripper
        lo, hi = (float(v) for v in self.normalizer.gripper_values)
        return ChunkBlend(self.horizon, self.streams[self.action_stream].period_ns,
                          self._chunk_decay(), () if gi is None else ((gi, lo, hi),))

    def _chunk_decay(self) -> float:
        """The blend's decay: ``--chunk-decay`` where evaluation set one
        (:func:`mrest.chunks.set_chunk_decay`), else the config's."""
        override = getattr(self, "chunk_decay_override", None)
        return float(self.cfg.chunk_decay if override is None else override)

    @property
    def device(self) -> torch.device:
        return self.head.mlp[-1].weight.device

    def train(self, mode: bool = True) -> MResTPolicy:
        super().train(mode)
        if not self.finetune_vlm:
            self.backbone.eval()  # frozen: always eval mode
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        """What the optimiser gets: everything but the frozen backbone."""
        return [p for n, p in self.named_parameters()
                if p.requires_grad and (self.finetune_vlm or not n.startswith("backbone."))]

    def reset(self) -> None:
        """No per-episode state: stage outputs are cached by the caller."""

    @property
    def augmenting(self) -> bool:
        return self.training and self.aug_cfg.enabled

    # ------------------------------------------------------------------ text
    def text_embedding(self, texts: list[str]) -> torch.Tensor:
        """list of B instructions -> (B, T); memoised per string while the VLM is frozen."""
        if self.finetune_vlm:
            return self.backbone.text_features(list(texts)).to(self.device)
        todo = sorted({t for t in texts if t not in self._text_cache})
        if todo:
            with torch.no_grad():
                emb = self.backbone.text_features(todo).float()
            for t, e in zip(todo, emb, strict=True):
                self._text_cache[t] = e.to(self.device)
        return torch.stack([self._text_cache[t].to(self.device) for t in texts])

    # ------------------------------------------------------------------ slow
    def third_person_view(self, images: torch.Tensor, offsets: torch.Tensor | None = None
                          ) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, 3, S, S) float geometric view (no pixel-level change)."""
        return aug.view(aug.to_float_nchw(images.to(self.device)), self.tp_geom, offsets)

    def vlm_features(self, images: torch.Tensor, offsets: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, L, N, D) backbone tokens of the given crop (centre)."""
        x = self.third_person_view(images, offsets)
        if self.finetune_vlm:
            return self.backbone.image_features(x)
        with torch.no_grad():
            return self.backbone.image_features(x).float()

    def random_tp_offsets(self, batch: int) -> torch.Tensor:
        """(B, 2) crop offsets drawn from the fixed set the feature cache stores."""
        pick = torch.randint(0, len(self.tp_offsets), (batch,))
        return torch.tensor(self.tp_offsets, dtype=torch.long)[pick]

    def slow_forward(self, inputs: StageInputs, features: torch.Tensor | None = None,
                     prior: torch.Tensor | None = None) -> torch.Tensor:
        """-> (B, N, W) tokens. ``features`` (B, L, N, D) skips the backbone (feature cache);
        ``prior`` (B, N), their frozen grounding logits (:meth:`grounding_logits`) computed
        once ahead (the static keypoint scenes), skips those too."""
        assert self.slow_adapter is not None and self.tp_stream is not None
        text = self.text_embedding(inputs.instruction)
        if features is None:
            images = _last(inputs.streams[self.tp_stream])
            offsets = self.random_tp_offsets(images.shape[0]) if self.augmenting else None
            features = self.vlm_features(images, offsets)
        features = features.to(self.device).float()
        tokens = self.slow_adapter(features, text)                          # (B, N, W)
        keypoints = None
        if self.target is not None:
            if prior is None:
                prior = self._grounding(features, text)                      # (B, N) | None
            keypoints = self.target(tokens, prior)                           # (B, K, W)
        tokens = pool_patches(tokens, self.fusion_token_pool)                # (B, N', W)
        if keypoints is not None:
            tokens = torch.cat([tokens, keypoints], dim=1)                   # (B, N' + K, W)
        missing = inputs.stream_missing.get(self.tp_stream)
        return self._fill(tokens, None if missing is None else _last(missing), self.slow_missing)

    def grounding_logits(self, features: torch.Tensor, instructions: list[str]
                         ) -> torch.Tensor | None:
        """(B, L, N, D) frozen features and B instructions -> (B, N) the frozen VLM's
        zero-shot grounding logits the target token starts from (None: no prior). Constant
        for a frozen VLM, so callers may compute them once (``slow_forward``'s ``prior``)."""
        if self.finetune_vlm:
            raise ValueError("grounding logits change as a finetuned VLM trains: compute them "
                             "in slow_forward")
        with torch.no_grad():
            return self._grounding(features.to(self.device).float(),
                                   self.text_embedding(instructions))

    def _grounding(self, features: torch.Tensor, text: torch.Tensor) -> torch.Tensor | None:
        """(B, N) frozen zero-shot patch-text logits for the target query, if enabled."""
        if not self.grounding_prior:
            return None
        with torch.set_grad_enabled(self.finetune_vlm and torch.is_grad_enabled()):
            return self.backbone.patch_text_logits(features, text)

    # ------------------------------------------------------------------ mid
    def wrist_input(self, images: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, 3, S, S) normalised; augmented (asymmetric) in training."""
        x = aug.to_float_nchw(images.to(self.device))
        if self.augmenting:
            x = aug.view(x, self.wrist_geom, aug.random_offsets(x.shape[0], self.wrist_geom))
            x = aug.pixel_augment(x, self.jitter)
        else:
            x = aug.view(x, self.wrist_geom)
        return (x - WRIST_MEAN) / WRIST_STD

    def mid_forward(self, inputs: StageInputs, slow_tokens: torch.Tensor | None,
                    slow_missing: torch.Tensor | None) -> torch.Tensor:
        """-> (B, 2, W): CLS of the third-person and of the wrist transformer (+ the K
        keypoint tokens, (B, 2 + K, W), with ``target_token``)."""
        bsz = len(inputs.instruction)
        if self.wrist is not None and self.wrist_stream is not None:
            text = self.text_embedding(inputs.instruction)
            images = _last(inputs.streams[self.wrist_stream])
            wrist = self.wrist(self.wrist_input(images), text)      # (B, Nw, W)
            wmiss = inputs.stream_missing.get(self.wrist_stream)
            wrist = self._fill(wrist, None if wmiss is None else _last(wmiss),
                               self.wrist_missing)
        else:  # a chain without the wrist camera (ablation): a learned constant
            wrist = self.wrist_missing.expand(bsz, -1, -1)
        if slow_tokens is None:
            slow_tokens = self.slow_missing.expand(bsz, -1, -1)
        else:
            slow_tokens = self._fill(slow_tokens.to(self.device), slow_missing,
                                     self.slow_missing)
        cls = self.fusion(slow_tokens, wrist)                             # (B, 2, W)
        if self.n_keypoints:  # the keypoint tokens go on to the head as well
            cls = torch.cat([cls, slow_tokens[:, -self.n_keypoints:]], dim=1)  # (B, 2 + K, W)
        return cls

    # ------------------------------------------------------------------ fast
    def fast_raw(self, inputs: StageInputs, mid_out: torch.Tensor | None,
                 mid_missing: torch.Tensor | None) -> torch.Tensor:
        """-> (B, H * A) head outputs (H = ``action_chunk``): normalised continuous dims,
        gripper logit if discrete."""
        parts = []
        for s in self.vector_streams:
            x = inputs.streams[s].to(self.device).float()           # (B, k, *shape)
            x = self._read_dims(s, x.flatten(2))                     # (B, k, d)
            x = self.normalizer.normalize(s, x)                     # (B, k, d)
            miss = inputs.stream_missing.get(s)
            if miss is not None:
                x = torch.where(miss.to(self.device)[..., None], self.vector_missing[s], x)
            parts.append(x.flatten(1))
        vec = self.vector_embed(torch.cat(parts, dim=1))            # (B, W)
        if self.fast_text is not None:
            vec = vec + self.fast_text(self.text_embedding(inputs.instruction))  # (B, W)
        bsz = vec.shape[0]
        if mid_out is None:
            mid_out = self.mid_missing.expand(bsz, -1, -1)
        else:
            mid_out = self._fill(mid_out.to(self.device), mid_missing, self.mid_missing)
        parts = [mid_out.flatten(1), vec]
        if self.keypoint_head is not None:
            kp = self.keypoint_head.offsets(mid_out[:, 2:2 + self.n_keypoints])  # (B, K, 2)
            parts.append(kp.flatten(1))
        if self.wrist_offset is not None:
            parts.append(self.wrist_offset(mid_out[:, 1]))                      # (B, 2)
        return self.head(torch.cat(parts, dim=1))

    def to_action(self, raw: torch.Tensor, fast: StageInputs | None = None) -> torch.Tensor:
        """(B, H * A) head outputs -> (B, A) action in env units, or (B, H, A) chunk.

        With ``target_relative`` the head's motion dims say where the target should be
        relative to the hand; the lead observed in ``fast`` (the fast stage's inputs) turns
        them back into the suite's per-tick target move."""
        raw = raw.reshape(raw.shape[0], self.horizon, self.action_dim)            # (B, H, A)
        act = self.normalizer.unnormalize(self.action_stream, raw)
        gi = self.normalizer.discrete_gripper
        if gi is not None:
            lo, hi = self.normalizer.gripper_values
            act[..., gi] = torch.where(raw[..., gi] > 0, hi, lo)
        if self.target_lead is not None:
            if fast is None:
                raise ValueError("a target-relative policy needs the fast inputs to act")
            dims = list(self.target_lead.action_index)
            act[:, 0, dims] = act[:, 0, dims] - self.observed_lead(fast)
        return act[:, 0] if self.horizon == 1 else act

    def observed_lead(self, fast: StageInputs) -> torch.Tensor:
        """(B, 3) commanded target minus hand in the newest proprio sample the fast stage
        read (0 where it is missing: at an episode's start the target is the hand)."""
        assert self.target_lead is not None
        s = self.target_lead.stream
        x = _last(fast.streams[s]).to(self.device).float().flatten(1)            # (B, d)
        lead = x[:, list(self.target_lead.index)]                                # (B, 3)
        miss = fast.stream_missing.get(s)
        if miss is not None:
            lead = torch.where(_last(miss).to(self.device)[:, None], 0.0, lead)
        return lead

    # ------------------------------------------------------------------ StagedPolicy
    def stage_forward(self, stage: str, inputs: StageInputs) -> Any:
        """The VLM stage -> (B, N, W) tokens; the fusion stage (the wrist camera's, else the
        VLM's) -> (B, 2 + K, W); the last stage -> (B, A) env action (or (B, H, A), the next
        H actions, with ``action_chunk`` H > 1). A stage holding several roles runs them in
        that order."""
        if stage not in self._upstream:
            raise KeyError(f"unknown stage {stage!r}; stages: {[s.name for s in self.stages]}")
        up = self._upstream[stage]
        parts = self._run_stage(stage, inputs,
                                None if up is None else inputs.upstream.get(up),
                                None if up is None else inputs.upstream_missing.get(up))
        if stage == self.head_stage:
            return self.to_action(parts["raw"], inputs)
        return parts["output"]

    def _run_stage(self, stage: str, inputs: StageInputs, up: torch.Tensor | None,
                   up_missing: torch.Tensor | None, features: torch.Tensor | None = None
                   ) -> dict[str, torch.Tensor]:
        """The roles ``stage`` holds, in chain order -> {"tokens", "fused", "raw"} (those it
        computed) and "output" (what goes downstream)."""
        out: dict[str, torch.Tensor] = {}
        x, miss = up, up_missing
        if stage == self.vlm_stage:
            x, miss = self.slow_forward(inputs, features), None             # (B, N + K, W)
            out["tokens"] = x
        if stage == self.fusion_stage:
            x, miss = self.mid_forward(inputs, x, miss), None               # (B, 2 + K, W)
            out["fused"] = x
        if stage == self.head_stage:
            x = self.fast_raw(inputs, x, miss)                              # (B, H * A)
            out["raw"] = x
        assert x is not None, f"stage {stage!r} computed nothing"
        out["output"] = x
        return out

    def monolithic_action(self, inputs: dict[str, StageInputs]) -> torch.Tensor:
        """The whole chain in one call (no caching): stage -> inputs with one row per control
        tick each -> (B, A)."""
        parts: dict[str, dict[str, torch.Tensor]] = {}
        for st in self.stages:
            up = self._upstream[st.name]
            inp = inputs[st.name]
            parts[st.name] = self._run_stage(
                st.name, inp, None if up is None else parts[up]["output"],
                None if up is None else inp.upstream_missing.get(up))
        return self.to_action(parts[self.head_stage]["raw"], inputs[self.head_stage])

    # ------------------------------------------------------------------ training
    def batch_parts(self, batch: TrainBatch) -> dict[str, dict[str, torch.Tensor]]:
        """Every stage's parts (:meth:`_run_stage`) over a rate-aware batch, each stage once
        per distinct tick; the last stage's ``"raw"`` is (Bf, H * A)."""
        dev = self.device
        parts: dict[str, dict[str, torch.Tensor]] = {}
        for st in self.stages:
            up = self._upstream[st.name]
            inp = batch.inputs[st.name]
            up_out = None if up is None else \
                parts[up]["output"][batch.rows[st.name].to(dev)]       # (B_stage, ...)
            parts[st.name] = self._run_stage(
                st.name, inp, up_out, None if up is None else inp.upstream_missing.get(up),
                batch.vlm_features if st.name == self.vlm_stage else None)
        return parts

    def forward(self, batch: TrainBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """Behaviour-cloning loss over a rate-aware batch -> (loss, info)."""
        dev = self.device
        parts = self.batch_parts(batch)
        raw = parts[self.head_stage]["raw"]                                   # (Bf, H * A)
        loss, info = self.bc_loss(raw, batch.action.to(dev),
                                  None if batch.action_valid is None
                                  else batch.action_valid.to(dev))
        if (self.keypoint_loss_weight > 0 and self.keypoint_head is not None
                and batch.keypoints is not None and batch.keypoint_valid is not None):
            assert self.vlm_stage is not None
            tokens = parts[self.vlm_stage]["tokens"]                          # (Bv, N + K, W)
            kp = self.keypoint_head.loss(tokens[:, -self.n_keypoints:],
                                         batch.keypoints.to(dev)[:, :self.n_keypoints],
                                         self._keypoint_mask(batch))
            loss = loss + self.keypoint_loss_weight * kp
            info["loss_keypoint"] = float(kp.detach())
        if self.keypoint_loss_weight > 0 and self.keypoint_head is not None and batch.scenes:
            sc = batch.scenes
            tokens = self.slow_forward(sc.slow_inputs(), sc.features, sc.prior)  # (S, N, W)
            kp = self.keypoint_head.loss(tokens[:, -self.n_keypoints:], sc.xy.to(dev),
                                         sc.valid.to(dev))
            loss = loss + self.keypoint_loss_weight * kp
            info["loss_keypoint_scenes"] = float(kp.detach())
        if (self.keypoint_loss_weight > 0 and self.wrist_offset is not None
                and batch.wrist_offset is not None and batch.wrist_offset_valid is not None):
            assert self.wrist_stage is not None
            wo = self._wrist_offset_loss(parts[self.wrist_stage]["fused"], batch)
            loss = loss + self.keypoint_loss_weight * wo
            info["loss_wrist_offset"] = float(wo.detach())
        info["loss"] = float(loss.detach())
        return loss, info

    def _wrist_offset_loss(self, mid_out: torch.Tensor, batch: TrainBatch) -> torch.Tensor:
        """Masked squared error of the wrist offset, in units of WRIST_OFFSET_SCALE_M."""
        assert self.wrist_offset is not None and batch.wrist_offset is not None
        assert batch.wrist_offset_valid is not None
        valid = batch.wrist_offset_valid.to(self.device)
        assert self.wrist_stage is not None and self.wrist_stream is not None
        missing = batch.inputs[self.wrist_stage].stream_missing.get(self.wrist_stream)
        if missing is not None:
            valid = valid & ~_last(missing).to(self.device)
        pred = self.wrist_offset(mid_out[:, 1])                                 # (Bm, 2)
        err = (pred - batch.wrist_offset.to(self.device) / WRIST_OFFSET_SCALE_M).pow(2).sum(-1)
        return masked_mean(err, valid)

    def _keypoint_mask(self, batch: TrainBatch) -> torch.Tensor:
        """(Bs, K) labels to use: valid and the slow row had its image."""
        assert batch.keypoint_valid is not None
        valid = batch.keypoint_valid[:, :self.n_keypoints].to(self.device)
        assert self.vlm_stage is not None and self.tp_stream is not None
        missing = batch.inputs[self.vlm_stage].stream_missing.get(self.tp_stream)
        if missing is not None:
            valid = valid & ~_last(missing).to(self.device).view(-1, 1)
        return valid

    def bc_loss(self, raw: torch.Tensor, action: torch.Tensor,
                valid: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """MSE (or L1 or Huber, ``action_loss``) on normalised continuous dims + BCE on a
        discrete gripper.

        raw (B, H * A); action (B, A) or (B, H, A) labels; valid (B, H) marks the chunk
        entries that lie inside their episode (the rest are left out of the loss)."""
        bsz, h, a = raw.shape[0], self.horizon, self.action_dim
        action = action.float().view(bsz, -1, a)
        if action.shape[1] != h:
            raise ValueError(f"{action.shape[1]} action labels per row for a chunk of {h}")
        keep = (torch.ones(bsz, h, dtype=torch.bool, device=raw.device) if valid is None
                else valid.to(raw.device).view(bsz, h)).reshape(-1)
        raw = raw.reshape(bsz * h, a)[keep]                                       # (N, A)
        action = action.reshape(bsz * h, a)[keep]                                 # (N, A)
        target = self.normalizer.normalize(self.action_stream, action)
        gi = self.normalizer.discrete_gripper
        cont = torch.ones(self.action_dim, dtype=torch.bool, device=raw.device)
        info: dict[str, float] = {}
        loss = raw.new_zeros(())
        if gi is not None:
            cont[gi] = False
            hi = self.normalizer.gripper_values[1]
            g_target = (action[:, gi] >= hi - 1e-6).float()
            g_loss = F.binary_cross_entropy_with_logits(raw[:, gi], g_target)
            loss = loss + self.gripper_loss_weight * g_loss
            info["loss_gripper"] = float(g_loss.detach())
            info["gripper_acc"] = float(((raw[:, gi] > 0).float() == g_target).float().mean())
        if cont.any():
            name, term = continuous_loss(raw[:, cont], target[:, cont], self.action_loss)
            loss = loss + term
            info[name] = float(term.detach())
        info["loss"] = float(loss.detach())
        return loss, info

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _fill(x: torch.Tensor, missing: torch.Tensor | None, learned: torch.Tensor
              ) -> torch.Tensor:
        """Replace rows where ``missing`` (B,) is True by the learned embedding."""
        if missing is None:
            return x
        m = missing.to(x.device).view(-1, *([1] * (x.dim() - 1)))
        return torch.where(m, learned.expand_as(x), x)

    def stage_parameters(self) -> dict[str, dict[str, int]]:
        """stage -> {"total", "trainable"} parameter counts (the VLM counts in the slow stage)."""
        roles = ((self.vlm_stage, ("backbone.", "slow_adapter.", "slow_missing", "target.",
                                   "keypoint_head.")),
                 (self.wrist_stage or self.fusion_stage, ("wrist.", "wrist_missing")),
                 (self.fusion_stage, ("fusion.", "mid_missing", "wrist_offset.")),
                 (self.head_stage, ("vector_embed.", "vector_missing.", "head.", "fast_text.")))
        parts: dict[str, tuple[str, ...]] = {s.name: () for s in self.stages}
        for stage, prefixes in roles:
            if stage is not None:
                parts[stage] += prefixes
        if self.vlm_stage is None:  # the backbone still embeds the instruction
            parts[self.head_stage] += ("backbone.",)
        trainable = {id(p) for p in self.trainable_parameters()}
        out = {}
        for stage, prefixes in parts.items():
            ps = [p for n, p in self.named_parameters() if n.startswith(prefixes)]
            out[stage] = {"total": sum(p.numel() for p in ps),
                          "trainable": sum(p.numel() for p in ps if id(p) in trainable)}
        return out

    def checkpoint_state(self) -> dict[str, torch.Tensor]:
        """Weights to save: the frozen backbone is identified by hash instead of copied."""
        return {k: v for k, v in self.state_dict().items()
                if self.finetune_vlm or not k.startswith("backbone.")}
