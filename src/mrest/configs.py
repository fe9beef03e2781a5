"""Typed configs and named presets (``paper``, ``cpu``): same code, different numbers.

Overrides use dotted paths and are parsed by the field's declared type (never ``eval``)::

    cfg = apply_overrides(preset("cpu"), ["train.epochs=3", "policy.wrist_widths=16,32",
                                          "policy.wrist_blocks=1,1"])

and the result is validated (:meth:`Config.validate`: finite numbers, ranges, known names,
combinations such as ``policy.heads`` dividing ``policy.width``), so every entry point that
builds a config from a preset and overrides gets one ``ValueError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any


@dataclass
class VLMConfig:
    """Which frozen vision-language backbone the slow stage uses."""

    backend: str = "auto"
    """"auto" (hf-clip if local CLIP weights are found, else "mini"), "hf-clip", "mini", ..."""
    model: str = "ViT-B/32"
    """hf-clip model name ("ViT-B/32", "ViT-B/16", a hub id) looked up in the local HF cache."""
    path: str | None = None
    """Local directory with the backbone's weights (overrides ``model``)."""
    finetune: bool = False
    """finetune_vlm: train the backbone too (robustness baseline; disables the feature cache)."""


@dataclass
class PolicyConfig:
    """Which policy to train, and the network sizes of the MResT policy."""

    kind: str = "mrest"
    """Which policy: "mrest" (multi-rate, this section's sizes), or a single-rate baseline
    reading the third-person camera, "bcz" or "rt1" (sizes in the ``bcz`` / ``rt1`` sections;
    ``mrest.models.baselines``). The checkpoint records it; evaluation reads it from there."""
    image_size: int | None = None
    """Third-person crop side fed to the VLM; None = the backbone's own input size."""
    wrist_image_size: int = 224
    """Wrist-camera crop side fed to the ResNet."""
    wrist_widths: tuple[int, ...] = (64, 128, 256, 512)
    """Channels of the ResNet stages (ResNet-18: 64, 128, 256, 512)."""
    wrist_blocks: tuple[int, ...] = (2, 2, 2, 2)
    """Basic blocks per ResNet stage (ResNet-18: 2, 2, 2, 2)."""
    wrist_stem_pool: bool = True
    """Max-pool after the stem (ResNet default; off keeps more tokens at small images)."""
    width: int = 256
    """Token width of the camera transformers and of the vector embedding."""
    fusion_layers: int = 3
    """Layers per camera transformer."""
    heads: int = 8
    """Attention heads."""
    ff_dim: int = 768
    """Feed-forward width of the camera transformers."""
    dropout: float = 0.1
    """Dropout in the camera transformers."""
    ft_window: int = 1
    """Number of most recent force-torque samples the fast stage reads (paper: 1)."""
    proprio_window: int = 1
    """Number of most recent proprioception samples the fast stage reads (paper: 1); more
    give the head the hand's recent motion (MT-Coarse's proprio has no velocity)."""
    target_relative: bool = False
    """Predict where the commanded target should be relative to the measured hand (a
    position command; label = observed lead + the expert's move), converted back to the
    suite's delta action inside the fast stage with the lead it observes (needs a suite that
    records ``target_lead``, :class:`mrest.streams.TargetLead`). The network itself does not
    read the lead then (it would copy it into its output). Not in the paper."""
    proprio_dims: tuple[int, ...] | None = None
    """Which dimensions of the proprioception stream the fast stage reads (None = all); e.g.
    ``0,1,2,3`` leaves out MT-Coarse's commanded-target lead (an ablation)."""
    head_hidden: int = 512
    """Hidden width of the action MLP."""
    head_layers: int = 2
    """Hidden layers of the action MLP."""
    target_token: bool = False
    """Add a text-conditioned spatial soft-argmax token to the slow tokens and pass it on to
    the head (not in the paper; mrest.models.keypoint)."""
    goal_token: bool = False
    """A second keypoint token for where the object must go (needs ``target_token``)."""
    fusion_token_pool: int = 1
    """Average-pool the third-person patch grid by this factor per side before the camera
    fusion (after the keypoint tokens have read the full grid): the fusion runs at the mid
    rate on every slow token, so 8 x 8 patches -> 4 x 4 cuts most of its cost. 1 = every
    patch (the paper)."""
    wrist_keypoint: bool = False
    """Read the named object's (x, y) offset from the hand off the wrist CLS and give it to
    the head (supervised by ``train.keypoint_loss_weight``; not in the paper)."""
    fast_text: bool = False
    """The fast head also reads the instruction (its embedding, mapped linearly, is added to
    the force-torque/proprio embedding; not in the paper). At an episode's first ticks the
    mid output does not exist yet, and the task decides the first gripper command (MT-Coarse's
    push closes the gripper first, the picks open it): without it the head guesses."""
    action_chunk: int = 1
    """Actions the fast stage predicts per tick, for its tick and the next ones at the action
    stream's rate (ACT-style chunking, blended at run time by ``mrest.chunks``; 1 = the paper's
    single-step head)."""
    chunk_decay: float = 0.01
    """Temporal-ensembling decay when blending chunks (ACT's k; weights exp(-k i), oldest
    first: larger follows the oldest chunk, negative the newest). Read at evaluation and run
    time, so ``mrest eval|run --chunk-decay`` can change it for a trained policy."""
    grounding_prior: bool = True
    """Start the target token's attention from the VLM's zero-shot patch-text grounding,
    where the backbone has one (``mini`` does; CLIP's patches are not text-aligned)."""


@dataclass
class BCZConfig:
    """Sizes of the BC-Z baseline (``policy.kind=bcz``; ``mrest.models.baselines.bcz``).
    ``policy.action_chunk``, ``policy.chunk_decay`` and ``policy.proprio_window`` apply too."""

    image_size: int = 224
    """Third-person crop side its FiLM ResNet reads."""
    widths: tuple[int, ...] = (64, 128, 256, 512)
    """Channels of the FiLM ResNet stages (BC-Z: ResNet-18)."""
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    """Basic blocks per FiLM ResNet stage (ResNet-18: 2, 2, 2, 2)."""
    width: int = 256
    """Width the pooled image feature (and the proprio embedding) is projected to."""
    head_hidden: int = 256
    """Hidden width of the action MLP."""
    head_layers: int = 2
    """Hidden layers of the action MLP."""
    proprio: bool = False
    """Also read proprioception (BC-Z does not: it acts from the image and the task)."""


@dataclass
class RT1Config:
    """Sizes of the RT-1 baseline (``policy.kind=rt1``; ``mrest.models.baselines.rt1``).
    ``policy.action_chunk``, ``policy.chunk_decay`` and ``policy.proprio_window`` apply too."""

    image_size: int = 224
    """Third-person crop side its FiLM conv net reads (RT-1: 300)."""
    widths: tuple[int, ...] = (64, 128, 256, 512)
    """Channels of the FiLM conv net's stages (a FiLM ResNet standing in for RT-1's
    FiLM-EfficientNet-B3)."""
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    """Basic blocks per stage of the FiLM conv net."""
    stem_pool: bool = True
    """Max-pool after the stem (off keeps a finer token grid at small images)."""
    width: int = 512
    """Token width of the transformer (RT-1: 512)."""
    layers: int = 8
    """Transformer layers (RT-1: 8)."""
    heads: int = 8
    """Attention heads."""
    ff_dim: int = 2048
    """Feed-forward width of the transformer."""
    dropout: float = 0.1
    """Dropout in the transformer."""
    tokens: int = 8
    """TokenLearner tokens per image (RT-1: 8)."""
    history: int = 6
    """Most recent third-person frames the stage reads per tick (RT-1: 6)."""
    bins: int = 256
    """Bins per action dimension (RT-1: 256): cross-entropy in training, bin centres out."""
    proprio: bool = False
    """Also read proprioception, as one more token (RT-1 does not)."""


@dataclass
class AugmentConfig:
    """Asymmetric augmentation (mrest.data.augment)."""

    enabled: bool = True
    """Augment during training (never at evaluation)."""
    resize_ratio: float = 226 / 224
    """Resize both cameras to this multiple of the crop size before cropping."""
    shift_ratio: float = 8 / 224
    """Replicate padding per side, as a fraction of the crop size (random shift range)."""
    third_person_offsets: int = 9
    """Fixed crop offsets of the third-person camera (the feature cache stores each)."""
    jitter_p: float = 0.8
    """Probability of colour jitter on a wrist image."""
    brightness: tuple[float, float] = (0.4, 0.8)
    """Wrist brightness jitter strength range."""
    contrast: tuple[float, float] = (0.4, 0.8)
    """Wrist contrast jitter strength range."""
    saturation: tuple[float, float] = (0.4, 0.6)
    """Wrist saturation jitter strength range."""
    hue: tuple[float, float] = (0.0, 0.5)
    """Wrist hue jitter strength range."""
    grayscale_p: float = 0.2
    """Probability of turning a wrist image to grayscale."""


@dataclass
class TrainConfig:
    """Behaviour cloning."""

    epochs: int = 60
    """Training epochs."""
    batch_size: int = 16
    """Control ticks (action samples) per step."""
    lr: float = 1e-4
    """AdamW peak learning rate."""
    weight_decay: float = 0.01
    """AdamW weight decay."""
    warmup_epochs: float = 5.0
    """Linear warm-up from 0, then cosine decay to 0."""
    grad_clip: float = 1.0
    """Max gradient norm."""
    backbone_lr_scale: float = 1.0
    """With ``vlm.finetune``, the VLM backbone's learning rate as a fraction of ``lr`` (ACT's
    separate backbone rate): a rate chosen for layers trained from scratch can wipe out what
    the backbone was pretrained to know. 1.0 = one rate for every parameter, as the
    finetuned-VLM cells of ``experiments/paper.toml`` were measured. Ignored while the VLM is
    frozen."""
    ema_decay: float = 0.0
    """Exponential moving average of the trainable weights (``mrest.train.ema``); the
    checkpoint saves the average, so evaluation and the runtime use it. Decay per step,
    ramped up over the first steps; 0 = off (the last step's weights)."""
    fused_adamw: bool = True
    """Torch's fused AdamW kernel (CPU, CUDA) instead of the multi-tensor one: the same
    update, with the optimiser step about 2x faster on the cpu preset's ~180 small tensors;
    float32 rounding differs at the last bit, so runs with True and False are not
    bit-identical."""
    preload_images_mib: int | None = None
    """Hold the image streams a batch reads (wrist camera; also third-person without the
    feature cache) of the training episodes in RAM, as stored (uint8), when together they fit
    this many MiB; else they are read through the store's chunk cache. Small at the cpu
    preset's sizes: a 64 px wrist frame is 12 KiB (MT-Coarse: ~80 frames an episode, so 900
    episodes ~ 0.9 GiB), a 96 px third-person frame 27 KiB. None = a third of the memory
    available when training starts (loading needs twice the size for a moment); 0 = never."""
    steps_per_epoch: int | None = None
    """Steps per epoch; None = one pass over all control ticks."""
    time_budget_s: float | None = None
    """Wall-clock seconds the whole ``train()`` call may take (setup and feature cache
    included); None = no budget. Set, the run times its first steps, then trains as many steps
    as the rest of the budget holds at that rate, at most ``epochs`` worth, with the
    learning-rate schedule (warm-up included) shrunk to that count so it still anneals
    (``mrest.train.budget``). The step count then depends on the machine; the run logs it,
    and a resumed run keeps it."""
    rate_grouped: bool = True
    """Batch whole groups of control ticks that share one mid tick (each wrist frame passes
    the CNN once per group); False = independent random control ticks."""
    feature_cache: bool = True
    """Read frozen VLM features from the on-disk cache instead of recomputing them."""
    cache_dir: str | None = None
    """Where the feature cache lives; None = ``<out>/feature_cache``."""
    gripper_loss_weight: float = 1.0
    """Weight of the gripper classification loss (when the gripper is discrete)."""
    action_loss: str = "mse"
    """Loss on the normalised continuous action dimensions: "mse" (the paper's BC), "l1"
    (ACT's choice: the median instead of the mean of the labels seen in one state, so
    "wait" and "move on" are not averaged into a crawl) or "huber" (BC-Z's; delta 1). RT-1
    always uses cross-entropy over its action bins."""
    keypoint_loss_weight: float = 0.0
    """Weight of the auxiliary loss on the keypoint tokens' world (x, y): the named object's
    start position and its goal, from each episode's privileged metadata (training only; the
    policy never reads privileged state). 0 = off, as in the paper."""
    keypoint_scenes: int = 0
    """Static scenes (a reset and one frame each, no expert) rendered from the data's suite,
    split and appearance to supervise the keypoint tokens too (``mrest.train.keypoint_scenes``;
    training only; needs ``keypoint_loss_weight`` > 0). 0 = only the demonstrations."""
    keypoint_scene_batch: int = 32
    """Static scenes per training step (with ``keypoint_scenes``)."""
    seed: int = 0
    """Seed of model init, sampling and augmentation."""
    device: str = "cpu"
    """Torch device ("cpu", "cuda")."""
    num_threads: int | None = None
    """torch intra-op threads; None = torch default; 0 = as many as idle cores by the load
    average, re-checked every 30 s while training (mrest.train.threads)."""
    ckpt_every_epochs: int = 1
    """Write a checkpoint (and resume state) every this many epochs."""
    log_every_steps: int = 20
    """TensorBoard scalar interval."""


@dataclass
class StagesConfig:
    """Edits of the stage chain that the dataset's suite record declares (``mrest.stage_chain``).

    The chain trained is the suite's (e.g. MT-Coarse: slow 5 Hz third person, mid 20 Hz wrist,
    fast 75 Hz force-torque + proprio) with these edits; the checkpoint stores the result and
    evaluation and the runtime read it from there. Empty = the suite's chain as recorded."""

    rate_hz: dict[str, float] = field(default_factory=dict)
    """stage -> tick rate (Hz): ``stages.rate_hz=mid:10`` or ``stages.rate_hz.mid=10``."""
    single_rate_hz: float | None = None
    """Every stage at this one rate (the paper's single-rate temporal baselines: 5 or 20)."""
    latency_ms: dict[str, float] = field(default_factory=dict)
    """stage -> output latency (ms) trained with (latency-aware setting; 0 = ideal)."""
    drop_streams: tuple[str, ...] = ()
    """Streams no stage reads (spatial ablations: ``wrist_rgb``, ``third_person_rgb``,
    ``force_torque``); a stage left without streams is removed from the chain."""


@dataclass
class Config:
    """Everything ``mrest train`` needs besides the data."""

    preset: str = "paper"
    """Name of the preset this config started from."""
    stages: StagesConfig = field(default_factory=StagesConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    bcz: BCZConfig = field(default_factory=BCZConfig)
    rt1: RT1Config = field(default_factory=RT1Config)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Config:
        return _from_dict(cls, d)

    def validate(self) -> Config:
        """Return self, or raise a ValueError naming the first bad field (see
        :func:`config_errors`). Whether the named device exists is checked at training time
        (``mrest.train.loop.check_device``): a checkpoint trained on CUDA loads anywhere."""
        errors = config_errors(self)
        if errors:
            raise ValueError(errors[0] if len(errors) == 1 else
                             f"{errors[0]} (and {len(errors) - 1} more: {'; '.join(errors[1:])})")
        return self


CHUNK = 16
"""Actions per chunk in both presets (Diffusion Policy predicts 16; 0.21 s at 75 Hz)."""


def preset(name: str) -> Config:
    """The named preset: ``paper`` (the paper's numbers) or ``cpu`` (minutes on 2 cores)."""
    if name == "paper":
        # the paper's architecture; the head predicts chunks of 16 actions (ACT-style, blended
        # at run time), which is not an architecture change of the stages: single-step heads
        # stall where the expert both waits and moves (docs/benchmarks.md)
        return Config(preset="paper", policy=PolicyConfig(action_chunk=CHUNK))
    if name == "cpu":
        return Config(
            preset="cpu",
            policy=PolicyConfig(image_size=None, wrist_image_size=64,
                                wrist_widths=(16, 32, 64, 128), wrist_stem_pool=True,
                                width=64, fusion_layers=2, heads=4, ff_dim=128, dropout=0.0,
                                head_hidden=256, target_token=True, goal_token=True,
                                wrist_keypoint=True, action_chunk=CHUNK),
            # wrist colour kept: a hue shift of up to 0.5 (and grayscale) on most wrist images
            # erases the colour that names the target; 0.02 + no grayscale measured 38.0 % vs
            # 27.3 % on the same demos and validation episodes (docs/benchmarks.md)
            augment=AugmentConfig(third_person_offsets=5, hue=(0.0, 0.02), grayscale_p=0.0),
            # intra-op threads by idle cores: a second thread trains 1.45x faster when its core
            # is idle and runs several times slower (spinning OpenMP workers) when another job
            # holds it, so the count follows the load (mrest.train.threads)
            # keypoint tokens + their auxiliary loss: with a few hundred demonstrations the
            # paper's architecture never learned to find the named object
            # (docs/benchmarks-history.md)
            train=TrainConfig(epochs=8, batch_size=64, lr=1e-3, warmup_epochs=1.0,
                              steps_per_epoch=None, log_every_steps=20, num_threads=0,
                              keypoint_loss_weight=1.0, keypoint_scenes=3000),
            # the baselines at the sizes of MResT's cpu wrist network; RT-1's conv net without
            # the stem pool so a 64 px frame still gives TokenLearner an 8 x 8 grid
            bcz=BCZConfig(image_size=64, widths=(16, 32, 64, 128), width=64),
            rt1=RT1Config(image_size=64, widths=(16, 32, 64), blocks=(1, 1, 1),
                          stem_pool=False, width=64, layers=2, heads=4, ff_dim=128,
                          dropout=0.0),
        )
    raise ValueError(f"unknown preset {name!r}; known: paper, cpu")


PRESETS = ("paper", "cpu")


# --- overrides ----------------------------------------------------------------------------

def flat_fields(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A config dict (``Config.to_dict()`` or as a JSON file stores it) as dotted field ->
    value, tuples as lists, so a live config and a stored one compare field by field."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat_fields(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def dataclass_from_dict(cls: type, d: dict[str, Any]) -> Any:
    """An instance of dataclass ``cls`` from its ``asdict`` form (e.g. JSON): nested
    dataclasses rebuilt, lists turned back into tuples where the field is a tuple, unknown keys
    ignored and missing ones left at their defaults."""
    return _from_dict(cls, d)


def _deep_tuple(v: Any) -> Any:
    return tuple(_deep_tuple(x) for x in v) if isinstance(v, list | tuple) else v


def _from_dict(cls: type, d: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        v, tp = d[f.name], hints[f.name]
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = _from_dict(tp, v)
        elif typing.get_origin(tp) is tuple or (
                _optional_inner(tp) is not None and typing.get_origin(_optional_inner(tp))
                is tuple):
            kwargs[f.name] = None if v is None else _deep_tuple(v)
        else:
            kwargs[f.name] = v
    return cls(**kwargs)


def _optional_inner(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and type(None) in typing.get_args(tp):
            return args[0]
    return None


def parse_value(text: str, tp: Any, key: str = "") -> Any:
    """Parse ``text`` as type ``tp`` (bool, int, float, str, X | None, tuple[...])."""
    inner = _optional_inner(tp)
    if inner is not None:
        return None if text.strip().lower() in ("none", "null", "") else parse_value(
            text, inner, key)
    if tp is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{key}: expected a boolean, got {text!r}")
    if tp in (int, float, str):
        try:
            return tp(text)
        except ValueError:
            raise ValueError(f"{key}: expected {tp.__name__}, got {text!r}") from None
    if typing.get_origin(tp) is dict:
        key_tp, val_tp = typing.get_args(tp)
        out = {}
        for part in (p.strip() for p in text.split(",") if p.strip()):
            if ":" not in part:
                raise ValueError(f"{key}: expected name:value pairs, got {text!r}")
            k, v = part.split(":", 1)
            out[parse_value(k, key_tp, key)] = parse_value(v, val_tp, key)
        return out
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        parts = [p for p in text.replace("(", "").replace(")", "").split(",") if p.strip()]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(parse_value(p, args[0], key) for p in parts)
        if len(parts) != len(args):
            raise ValueError(f"{key}: expected {len(args)} comma-separated values, got {text!r}")
        return tuple(parse_value(p, a, key) for p, a in zip(parts, args, strict=True))
    raise ValueError(f"{key}: cannot parse values of type {tp}")


def apply_overrides(cfg: Config, overrides: list[str]) -> Config:
    """Return a copy of ``cfg`` with ``a.b=value`` overrides applied (typed, no eval)."""
    cfg = Config.from_dict(cfg.to_dict())
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like section.field=value")
        key, text = item.split("=", 1)
        *path, leaf = key.strip().split(".")
        obj: Any = cfg
        if _set_dict_entry(cfg, path, leaf, text, key):
            continue
        for part in path:
            if not dataclasses.is_dataclass(obj) or not hasattr(obj, part):
                raise ValueError(f"unknown config section {part!r} in {key!r}")
            obj = getattr(obj, part)
        if not dataclasses.is_dataclass(obj) or leaf not in {f.name for f in
                                                             dataclasses.fields(obj)}:
            known = sorted(f.name for f in dataclasses.fields(obj)) if \
                dataclasses.is_dataclass(obj) else []
            raise ValueError(f"unknown config field {key!r}; fields here: {known}")
        tp = typing.get_type_hints(type(obj))[leaf]
        if dataclasses.is_dataclass(tp):
            raise ValueError(f"{key!r} is a section; set one of its fields")
        setattr(obj, leaf, parse_value(text, tp, key))
    return cfg.validate()


def _set_dict_entry(cfg: Config, path: list[str], leaf: str, text: str, key: str) -> bool:
    """``section.dict_field.name=value`` sets one entry of a dict field; False if ``path``
    does not name a dict field."""
    if len(path) != 2 or not hasattr(cfg, path[0]):
        return False
    obj = getattr(cfg, path[0])
    if not dataclasses.is_dataclass(obj) or path[1] not in {f.name for f in
                                                           dataclasses.fields(obj)}:
        return False
    tp = typing.get_type_hints(type(obj))[path[1]]
    if typing.get_origin(tp) is not dict:
        return False
    key_tp, val_tp = typing.get_args(tp)
    getattr(obj, path[1])[parse_value(leaf, key_tp, key)] = parse_value(text, val_tp, key)
    return True


# --- validation ---------------------------------------------------------------------------

_RANGES: dict[str, tuple[float, float, bool]] = {
    # dotted field -> (low, high, low is inclusive); every element of a tuple field; None ok
    "policy.image_size": (1, math.inf, True),
    "policy.wrist_image_size": (1, math.inf, True),
    "policy.wrist_widths": (1, math.inf, True),
    "policy.wrist_blocks": (1, math.inf, True),
    "policy.width": (1, math.inf, True),
    "policy.fusion_layers": (0, math.inf, True),
    "policy.heads": (1, math.inf, True),
    "policy.ff_dim": (1, math.inf, True),
    "policy.dropout": (0.0, 1.0, True),
    "policy.ft_window": (1, math.inf, True),
    "policy.proprio_window": (1, math.inf, True),
    "policy.head_hidden": (1, math.inf, True),
    "policy.head_layers": (0, math.inf, True),
    "policy.action_chunk": (1, math.inf, True),
    "policy.fusion_token_pool": (1, math.inf, True),
    "policy.chunk_decay": (-1e3, 1e3, True),
    "stages.rate_hz": (0.0, math.inf, False),
    "stages.single_rate_hz": (0.0, math.inf, False),
    "stages.latency_ms": (0.0, math.inf, True),
    "augment.resize_ratio": (1.0, math.inf, True),
    "augment.shift_ratio": (0.0, 0.5, True),
    "augment.third_person_offsets": (1, math.inf, True),
    "augment.jitter_p": (0.0, 1.0, True),
    "augment.brightness": (0.0, math.inf, True),
    "augment.contrast": (0.0, math.inf, True),
    "augment.saturation": (0.0, math.inf, True),
    "augment.hue": (0.0, 0.5, True),
    "augment.grayscale_p": (0.0, 1.0, True),
    "train.epochs": (0, math.inf, True),
    "train.batch_size": (1, math.inf, True),
    "train.lr": (0.0, math.inf, False),
    "train.weight_decay": (0.0, math.inf, True),
    "train.warmup_epochs": (0.0, math.inf, True),
    "train.grad_clip": (0.0, math.inf, False),
    "train.backbone_lr_scale": (0.0, math.inf, False),
    "train.ema_decay": (0.0, 1.0, True),
    "train.preload_images_mib": (0, math.inf, True),
    "train.steps_per_epoch": (1, math.inf, True),
    "train.time_budget_s": (0.0, math.inf, False),
    "train.gripper_loss_weight": (0.0, math.inf, True),
    "train.keypoint_loss_weight": (0.0, math.inf, True),
    "train.keypoint_scenes": (0, math.inf, True),
    "train.keypoint_scene_batch": (1, math.inf, True),
    "train.seed": (0, 2**32 - 1, True),
    "train.num_threads": (0, math.inf, True),
    "train.ckpt_every_epochs": (1, math.inf, True),
    "train.log_every_steps": (1, math.inf, True),
    "bcz.image_size": (1, math.inf, True),
    "bcz.widths": (1, math.inf, True),
    "bcz.blocks": (1, math.inf, True),
    "bcz.width": (1, math.inf, True),
    "bcz.head_hidden": (1, math.inf, True),
    "rt1.image_size": (1, math.inf, True),
    "rt1.widths": (1, math.inf, True),
    "rt1.blocks": (1, math.inf, True),
    "rt1.width": (1, math.inf, True),
    "rt1.layers": (1, math.inf, True),
    "rt1.heads": (1, math.inf, True),
    "rt1.ff_dim": (1, math.inf, True),
    "rt1.tokens": (1, math.inf, True),
    "rt1.history": (1, math.inf, True),
    "bcz.head_layers": (0, math.inf, True),
    "rt1.dropout": (0.0, 1.0, True),
    "rt1.bins": (2, math.inf, True),
}
"""Allowed ranges of the numeric fields (fields not listed only need to be finite)."""

VLM_BACKENDS = ("auto", "hf-clip", "mini")
"""Built-in ``vlm.backend`` names; others must be registered (``mrest.models.vlm``) first."""


def _range_text(low: float, high: float, inclusive: bool) -> str:
    if high == math.inf:
        return f"{'>=' if inclusive else '>'} {low:g}"
    return f"in [{low:g}, {high:g}]" if inclusive else f"in ({low:g}, {high:g}]"


def config_errors(cfg: Config) -> list[str]:
    """Every problem with ``cfg``, one line each naming the field: non-finite numbers,
    out-of-range values, unknown names, incompatible combinations."""
    errors: list[str] = []
    for section in ("stages", "vlm", "policy", "augment", "train", "bcz", "rt1"):
        obj = getattr(cfg, section)
        for f in dataclasses.fields(obj):
            key, value = f"{section}.{f.name}", getattr(obj, f.name)
            values = (tuple(value.values()) if isinstance(value, dict) else
                      value if isinstance(value, tuple) else (value,))
            if any(isinstance(v, float) and not math.isfinite(v) for v in values):
                errors.append(f"{key} must be a finite number, got {value!r}")
                continue
            rule = _RANGES.get(key)
            if rule is None or value is None:
                continue
            low, high, inclusive = rule
            bad = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)
                   and not ((v >= low if inclusive else v > low) and v <= high)]
            if bad:
                errors.append(f"{key} must be {_range_text(*rule)}, got {value!r}")
    p, a, t = cfg.policy, cfg.augment, cfg.train
    if isinstance(t.ema_decay, int | float) and t.ema_decay == 1.0:
        errors.append("train.ema_decay must be below 1 (1 would never move the average off "
                      "the initial weights); 0 turns the average off")
    if not p.wrist_widths or len(p.wrist_widths) != len(p.wrist_blocks):
        errors.append(f"policy.wrist_widths {p.wrist_widths!r} and policy.wrist_blocks "
                      f"{p.wrist_blocks!r} must be non-empty and of the same length")
    if p.heads >= 1 and p.width >= 1 and p.width % p.heads:
        errors.append(f"policy.heads ({p.heads}) must divide policy.width ({p.width})")
    for name in ("brightness", "contrast", "saturation", "hue"):
        lo, hi = getattr(a, name)
        if lo > hi:
            errors.append(f"augment.{name} must be a (low, high) range, got {(lo, hi)!r}")
    if not isinstance(cfg.vlm.backend, str) or not cfg.vlm.backend:
        errors.append(f"vlm.backend must be a backend name, got {cfg.vlm.backend!r}")
    elif cfg.vlm.backend not in VLM_BACKENDS and not _registered_backend(cfg.vlm.backend):
        errors.append(f"vlm.backend {cfg.vlm.backend!r} is unknown; choose from "
                      f"{', '.join(VLM_BACKENDS)} (or register one in mrest.models.vlm)")
    if p.kind not in POLICY_KINDS:
        errors.append(f"policy.kind {p.kind!r} is unknown; choose from {', '.join(POLICY_KINDS)}")
    for name, net in (("bcz", cfg.bcz), ("rt1", cfg.rt1)):
        if not net.widths or len(net.widths) != len(net.blocks):
            errors.append(f"{name}.widths {net.widths!r} and {name}.blocks {net.blocks!r} must "
                          "be non-empty and of the same length")
    if cfg.rt1.heads >= 1 and cfg.rt1.width >= 1 and cfg.rt1.width % cfg.rt1.heads:
        errors.append(f"rt1.heads ({cfg.rt1.heads}) must divide rt1.width ({cfg.rt1.width})")
    if p.kind != "mrest" and cfg.vlm.finetune:
        errors.append(f"vlm.finetune: the {p.kind} baseline reads only the VLM's text encoder, "
                      "frozen (its image network is trained from scratch)")
    if t.action_loss not in ACTION_LOSSES:
        errors.append(f"train.action_loss {t.action_loss!r} is unknown; choose from "
                      f"{', '.join(ACTION_LOSSES)}")
    if not DEVICE_PATTERN.fullmatch(str(t.device)):
        errors.append(f"train.device {t.device!r} is not a torch device name (cpu, cuda, "
                      "cuda:N, mps)")
    return errors


ACTION_LOSSES = ("mse", "l1", "huber")
"""``train.action_loss`` names."""

POLICY_KINDS = ("mrest", "bcz", "rt1")
"""``policy.kind`` names (``mrest.models.factory.build_policy`` builds each)."""

DEVICE_PATTERN = re.compile(r"cpu|cuda(:\d+)?|mps|xpu(:\d+)?")
"""Device names ``train.device`` accepts (whether it exists is checked at training time)."""


def _registered_backend(name: str) -> bool:
    """A backend registered at run time (only visible once ``mrest.models.vlm`` is imported)."""
    import sys

    vlm = sys.modules.get("mrest.models.vlm")
    try:
        return vlm is not None and name in vlm.available_backbones()
    except Exception:  # noqa: BLE001 - a registry problem is not this config's problem
        return False
