"""What the single-rate baselines share: one stage, one camera, the instruction, chunked actions.

A baseline is a chain of one stage (``mrest.stage_chain.single_stage_chain``) that reads the
suite's third-person camera (a window of its most recent frames for RT-1) and, only with
``bcz.proprio`` / ``rt1.proprio``, proprioception; it ticks at one rate and returns the action. It
implements :class:`mrest.policy_api.StagedPolicy` like MResT, so training, evaluation and the
runtime drive it through the same per-stage code:

* the instruction is embedded by the frozen VLM's text encoder (memoised per string), which
  stands in for BC-Z's sentence encoder and RT-1's Universal Sentence Encoder; the VLM's image
  tower is not used (each baseline trains its own image network), so nothing is feature-cached;
* the normaliser lives inside (``self.normalizer``); a two-valued gripper is discrete;
* the stage predicts ``policy.action_chunk`` actions at the action stream's rate, blended at
  run time by :mod:`mrest.chunks` like every chunking stage: a stage at 5 Hz has to cover the
  15 control ticks of 75 Hz between its ticks (RT-1 and BC-Z act at 3 and 10 Hz in action
  spaces whose one step spans that gap; here an action is one control tick's target move);
* missing inputs (the first frames of an episode) are replaced by learned embeddings.

Subclasses define :meth:`SingleStagePolicy.encode` (images -> features) and the head and loss
(:meth:`~SingleStagePolicy.head_raw`, :meth:`~SingleStagePolicy.raw_to_action`,
:meth:`~SingleStagePolicy.loss`).
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
import torch
from torch import nn

from mrest.chunks import ChunkBlend
from mrest.configs import AugmentConfig, BCZConfig, PolicyConfig, RT1Config
from mrest.data import augment as aug
from mrest.models.normalize import Normalizer
from mrest.models.policy import StageRoles, TrainBatch
from mrest.models.vlm.base import VLMBackbone
from mrest.policy_api import StageInputs
from mrest.streams import StageSpec, StreamKind, StreamSpec, validate_stages

IMAGE_MEAN, IMAGE_STD = 0.5, 0.25


class SingleStagePolicy(nn.Module, abc.ABC):
    """A one-stage :class:`~mrest.policy_api.StagedPolicy` over one camera (module docstring)."""

    kind = ""
    """``policy.kind`` of the subclass (recorded in the checkpoint)."""
    pixel_augment = False
    """Colour-jitter the camera in training too (besides the random crop)."""

    def __init__(self, cfg: BCZConfig | RT1Config, policy_cfg: PolicyConfig,
                 streams: dict[str, StreamSpec], stages: tuple[StageSpec, ...],
                 backbone: VLMBackbone, augment: AugmentConfig | None = None,
                 action_stream: str | None = None):
        super().__init__()
        validate_stages(stages, streams)
        if len(stages) != 1:
            raise ValueError(f"the {self.kind} baseline is one stage; got the chain "
                             f"{[s.name for s in stages]}")
        self.cfg, self.policy_cfg = cfg, policy_cfg
        self.aug_cfg = augment or AugmentConfig(enabled=False)
        self.stages, self.streams = tuple(stages), dict(streams)
        st = self.stages[0]
        cams = [s for s in st.streams if self.streams[s].kind == StreamKind.RGB]
        if len(cams) != 1:
            raise ValueError(f"the {self.kind} baseline reads one camera; stage {st.name!r} "
                             f"reads {cams}")
        self.camera = cams[0]
        self.history = st.window(self.camera)
        self.vector_streams = tuple(s for s in st.streams if s != self.camera)
        if action_stream is None:
            acts = [s.name for s in self.streams.values() if s.kind == StreamKind.ACTION]
            if len(acts) != 1:
                raise ValueError(f"need exactly one action stream, found {acts}")
            action_stream = acts[0]
        self.action_stream = action_stream
        self.action_dim = int(self.streams[action_stream].shape[0])
        self.horizon = int(policy_cfg.action_chunk)
        self.backbone = backbone
        backbone.freeze()
        self.finetune_vlm = False
        # what the training loop asks of a policy (MResT's parts these baselines do not have)
        self.roles = StageRoles(None, None, None, None, None, st.name)
        self.tp_stream = self.wrist_stream = None
        self.target_lead = self.keypoint_head = None
        self.n_keypoints = 0
        self.image_streams: tuple[str, ...] = (self.camera,)
        """Image streams training holds in RAM (``mrest.train.loop.preload_images``)."""
        self.notes: list[str] = []
        self.geom = aug.CropGeometry.for_size(cfg.image_size, self.aug_cfg.resize_ratio,
                                              self.aug_cfg.shift_ratio)
        a = self.aug_cfg
        self.jitter = aug.JitterParams(p=a.jitter_p, brightness=a.brightness,
                                       contrast=a.contrast, saturation=a.saturation, hue=a.hue,
                                       grayscale_p=a.grayscale_p)
        dims = {s: int(np.prod(self.streams[s].shape)) for s in self.vector_streams}
        self.vector_in = sum(st.window(s) * d for s, d in dims.items())
        self.vector_missing = nn.ParameterDict(
            {s: nn.Parameter(torch.zeros(d)) for s, d in dims.items()})
        self.normalizer = Normalizer({**dims, action_stream: self.action_dim})
        self._text_cache: dict[str, torch.Tensor] = {}
        self.gripper_loss_weight = 1.0
        """Weight of the discrete-gripper term of the loss."""
        self.action_loss = "mse"
        """``train.action_loss`` (BC-Z reads it; RT-1's loss is cross-entropy over bins)."""
        self.keypoint_loss_weight = 0.0
        """Unused (the baselines have no keypoint tokens); set by the loop like MResT's."""
        period = self.streams[action_stream].period_ns * self.horizon
        if period < round(1e9 / st.rate_hz):
            self.notes.append(f"{self.kind}: a chunk of {self.horizon} actions covers "
                              f"{period / 1e6:.0f} ms of the {1e3 / st.rate_hz:.0f} ms between "
                              "ticks; the last action is held (raise policy.action_chunk)")

    # ------------------------------------------------------------------ plumbing
    @property
    def device(self) -> torch.device:
        return self.normalizer.gripper_values.device

    def train(self, mode: bool = True) -> SingleStagePolicy:
        super().train(mode)
        self.backbone.eval()  # frozen text encoder: always eval mode
        return self

    def reset(self) -> None:
        """No per-episode state: the history window comes from the stream buffers."""

    @property
    def augmenting(self) -> bool:
        return self.training and self.aug_cfg.enabled

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Everything but the frozen VLM."""
        return [p for n, p in self.named_parameters()
                if p.requires_grad and not n.startswith("backbone.")]

    def checkpoint_state(self) -> dict[str, torch.Tensor]:
        """Weights to save: the frozen VLM is identified by hash instead of copied."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith("backbone.")}

    def fit_normalizer(self, samples: dict[str, np.ndarray], action: str) -> None:
        """Fit the normaliser on ``stream -> (N, d)`` samples."""
        self.normalizer.fit(samples, action=action)

    @property
    def chunk_blend(self) -> ChunkBlend | None:
        """How the stage's chunks become actions (None without chunking)."""
        if self.horizon == 1:
            return None
        gi = self.normalizer.discrete_gripper
        lo, hi = (float(v) for v in self.normalizer.gripper_values)
        return ChunkBlend(self.horizon, self.streams[self.action_stream].period_ns,
                          self._chunk_decay(),
                          () if gi is None else ((gi, lo, hi),))

    def _chunk_decay(self) -> float:
        """The blend's decay: ``--chunk-decay`` where evaluation set one
        (:func:`mrest.chunks.set_chunk_decay`), else the config's."""
        override = getattr(self, "chunk_decay_override", None)
        return float(self.policy_cfg.chunk_decay if override is None else override)

    # ------------------------------------------------------------------ inputs
    def text_embedding(self, texts: list[str]) -> torch.Tensor:
        """list of B instructions -> (B, T) frozen text embeddings, memoised per string."""
        todo = sorted({t for t in texts if t not in self._text_cache})
        if todo:
            with torch.no_grad():
                emb = self.backbone.text_features(todo).float()
            for t, e in zip(todo, emb, strict=True):
                self._text_cache[t] = e.to(self.device)
        return torch.stack([self._text_cache[t].to(self.device) for t in texts])

    def images(self, inputs: StageInputs) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The camera window -> (B, T, 3, S, S) normalised views (one random crop per row in
        training, the same for all its frames) and (B, T) missing mask (None = all present)."""
        x = inputs.streams[self.camera].to(self.device)                  # (B, T, H, W, 3)
        bsz, t = x.shape[:2]
        x = aug.to_float_nchw(x.flatten(0, 1))                            # (B*T, 3, H, W)
        offsets = None
        if self.augmenting:
            offsets = aug.random_offsets(bsz, self.geom).repeat_interleave(t, dim=0)
        x = aug.view(x, self.geom, offsets)                               # (B*T, 3, S, S)
        if self.augmenting and self.pixel_augment:
            x = aug.pixel_augment(x, self.jitter)
        x = ((x - IMAGE_MEAN) / IMAGE_STD).view(bsz, t, *x.shape[1:])
        miss = inputs.stream_missing.get(self.camera)
        return x, None if miss is None else miss.to(self.device)

    def vectors(self, inputs: StageInputs) -> torch.Tensor | None:
        """(B, vector_in) normalised vector streams, missing samples learned (None: none)."""
        if not self.vector_streams:
            return None
        parts = []
        for s in self.vector_streams:
            x = inputs.streams[s].to(self.device).float().flatten(2)      # (B, k, d)
            x = self.normalizer.normalize(s, x)
            miss = inputs.stream_missing.get(s)
            if miss is not None:
                x = torch.where(miss.to(self.device)[..., None], self.vector_missing[s], x)
            parts.append(x.flatten(1))
        return torch.cat(parts, dim=1)

    # ------------------------------------------------------------------ StagedPolicy
    @abc.abstractmethod
    def head_raw(self, inputs: StageInputs) -> torch.Tensor:
        """One tick's inputs -> the head's raw outputs (subclass)."""

    @abc.abstractmethod
    def raw_to_action(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw outputs -> (B, H, A) actions in env units (subclass)."""

    @abc.abstractmethod
    def loss(self, raw: torch.Tensor, action: torch.Tensor, valid: torch.Tensor
             ) -> tuple[torch.Tensor, dict[str, float]]:
        """Behaviour-cloning loss of raw outputs against (B, H, A) labels, (B, H) valid
        (subclass)."""

    def stage_forward(self, stage: str, inputs: StageInputs) -> Any:
        """The one stage -> (B, A) env action, or (B, H, A) with ``action_chunk`` H > 1."""
        if stage != self.stages[0].name:
            raise KeyError(f"unknown stage {stage!r}; stages: {[self.stages[0].name]}")
        act = self.raw_to_action(self.head_raw(inputs))                   # (B, H, A)
        return act[:, 0] if self.horizon == 1 else act

    def monolithic_action(self, inputs: dict[str, StageInputs]) -> torch.Tensor:
        """The whole chain in one call: with one stage, that stage."""
        return self.stage_forward(self.stages[0].name, inputs[self.stages[0].name])

    def forward(self, batch: TrainBatch) -> tuple[torch.Tensor, dict[str, float]]:
        """Behaviour-cloning loss over a batch (one row per control tick) -> (loss, info)."""
        raw = self.head_raw(batch.inputs[self.stages[0].name])
        bsz = raw.shape[0]
        action = batch.action.to(self.device).float().view(bsz, -1, self.action_dim)
        if action.shape[1] != self.horizon:
            raise ValueError(f"{action.shape[1]} action labels per row for a chunk of "
                             f"{self.horizon}")
        valid = (torch.ones(bsz, self.horizon, dtype=torch.bool, device=self.device)
                 if batch.action_valid is None else batch.action_valid.to(self.device)
                 .view(bsz, self.horizon))
        loss, info = self.loss(raw, action, valid)
        info["loss"] = float(loss.detach())
        return loss, info

    def gripper_split(self) -> tuple[int | None, torch.Tensor]:
        """(discrete gripper index or None, (A,) bool mask of the continuous dims)."""
        gi = self.normalizer.discrete_gripper
        cont = torch.ones(self.action_dim, dtype=torch.bool, device=self.device)
        if gi is not None:
            cont[gi] = False
        return gi, cont
