"""Behaviour cloning of the MResT policy on a multi-rate dataset.

``train(cfg, data, out)``: builds the policy for the dataset's streams and suite stages, fits the
normaliser, opens (or builds) the frozen-feature cache, then runs AdamW with warm-up + cosine
over rate-aware batches, writing TensorBoard scalars and, every ``ckpt_every_epochs``, a
checkpoint with the state to resume exactly where it stopped. Under ``torchrun`` the same loop
runs data-parallel, one global batch per step (``mrest.train.distributed``).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mrest.checkpoints.store import find_checkpoint, load_resume_state, save_checkpoint
from mrest.configs import Config, TrainConfig, flat_fields
from mrest.data.store import Dataset
from mrest.errors import ConfigError
from mrest.models.factory import build_policy, build_vlm, policy_stages
from mrest.models.policy import TrainBatch
from mrest.outputs import mark_if_new
from mrest.stage_chain import chain_text
from mrest.train.budget import StepBudget
from mrest.train.data import TrainData
from mrest.train.distributed import DistContext, global_loss, init_from_env, item_groups, step_share
from mrest.train.ema import WeightEMA
from mrest.train.feature_cache import FeatureCache
from mrest.train.keypoint_scenes import KeypointScenes, build_keypoint_scenes
from mrest.train.optim import make_optimizer, make_scheduler, move_horizon
from mrest.train.threads import AdaptiveThreads

if TYPE_CHECKING:
    from mrest.models.factory import Policy


@dataclass
class TrainResult:
    """What a training run produced."""

    out: Path
    checkpoint: Path
    epochs_done: int
    steps: int
    last_loss: float
    samples_per_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    rank: int = 0
    """This process's rank under torchrun (0 alone): only rank 0 writes and reports."""
    steps_per_epoch: int = 0
    """Steps in a full epoch (``steps / steps_per_epoch``: the epochs a time budget allowed)."""


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(f"[mrest train] {msg}", flush=True)


def setup(cfg: Config, data: str | Path, quiet: bool = True
          ) -> tuple[Dataset, Policy, dict[str, Any], TrainData]:
    """Dataset, fresh policy (normaliser fitted), VLM build record and training data."""
    torch.manual_seed(cfg.train.seed)
    ds = Dataset.open(data, validate=False)
    stages = policy_stages(cfg, ds.suite, ds.streams)
    _log(f"stage chain: {chain_text(stages)}", quiet)
    backbone, vlm_build = build_vlm(cfg.vlm)
    n_vlm = sum(p.numel() for p in backbone.parameters())
    mode = "finetuned" if cfg.vlm.finetune else "frozen"
    _log(f"VLM backend {vlm_build['backend']!r} ({n_vlm:,} params, {mode})", quiet)
    policy = build_policy(cfg, ds.streams, stages, backbone=backbone, suite=ds.suite)
    for note in policy.notes:
        _log(note, quiet)
    tdata = policy_train_data(ds, policy)
    fit_to_data(cfg, policy, tdata)
    return ds, policy, vlm_build, tdata


def policy_train_data(ds: Dataset, policy: Policy, split: str | None = "train",
                      episodes: Sequence[int] | None = None) -> TrainData:
    """The training rows ``policy`` learns from: its stages, chunk length, target lead and
    camera roles (the throughput benchmarks build theirs here too, so they time what training
    runs)."""
    return TrainData(ds, policy.stages, split=split, episodes=episodes,
                     action_chunk=policy.horizon, target_lead=policy.target_lead,
                     roles=policy.roles)


def fit_to_data(cfg: Config, policy: Policy, tdata: TrainData) -> None:
    """What a fresh policy takes from the data and config before training: the normaliser,
    the keypoint head's centre, the loss weights (the throughput benchmark calls this too)."""
    policy.fit_normalizer(tdata.vector_samples(), action=tdata.action_stream)
    if policy.keypoint_head is not None:
        xy, valid = tdata.keypoint_table(policy.tp_stream)
        k = policy.n_keypoints
        policy.keypoint_head.fit_centre(xy[:, :k], valid[:, :k])
    policy.gripper_loss_weight = cfg.train.gripper_loss_weight
    policy.action_loss = cfg.train.action_loss
    policy.keypoint_loss_weight = cfg.train.keypoint_loss_weight


def keypoint_scenes(cfg: Config, policy: Policy, ds: Dataset, tdata: TrainData,
                    quiet: bool) -> KeypointScenes | None:
    """The static keypoint scenes of ``train.keypoint_scenes`` (None when off, or when the
    data's episodes carry no keypoint labels: their suite does not describe its scenes)."""
    t = cfg.train
    if t.keypoint_scenes <= 0 or t.keypoint_loss_weight <= 0 or policy.keypoint_head is None:
        return None
    if not bool(tdata.keypoint_table(policy.tp_stream)[1].any()):
        _log("no keypoint labels in the data's episodes: static keypoint scenes skipped", quiet)
        return None
    t0 = time.perf_counter()
    scenes = build_keypoint_scenes(policy, ds, t.keypoint_scenes, seed=t.seed)
    how = ("rendered (the finetuned VLM encodes them at each step)" if scenes.features is None
           else "rendered and encoded")
    _log(f"{len(scenes)} static keypoint scenes {how} ({time.perf_counter() - t0:.1f}s)", quiet)
    return scenes


def open_cache(cfg: Config, out: Path, ds: Dataset, policy: Policy, tdata: TrainData,
               quiet: bool = True, ctx: DistContext | None = None) -> FeatureCache | None:
    """The frozen-feature cache of the training episodes (built where missing). Under torchrun
    each rank first builds the missing files of every ``world``-th episode, then, after a
    barrier, all of them read the whole cache."""
    if not cfg.train.feature_cache or cfg.vlm.finetune or policy.tp_stream is None:
        return None
    cache_dir = Path(cfg.train.cache_dir) if cfg.train.cache_dir else out / "feature_cache"
    frames = tdata.third_person_frames(policy.tp_stream)
    t0 = time.perf_counter()
    built = 0
    if ctx is not None and ctx.active:
        mine = list(frames)[ctx.rank::ctx.world]
        if mine:
            built = len(FeatureCache.open(cache_dir, ds, policy,
                                          {e: frames[e] for e in mine}).built)
        ctx.barrier()
        built = int(ctx.sum(built))
    cache = FeatureCache.open(cache_dir, ds, policy, frames)
    n = sum(len(f) for f in frames.values())
    _log(f"feature cache {cache.directory}: {n} frames x {cache.num_offsets} offsets, "
         f"{built + len(cache.built)} episodes computed in {time.perf_counter() - t0:.1f}s",
         quiet)
    return cache


def available_memory_bytes() -> int:
    """Memory available to a new allocation without swapping (``MemAvailable`` of
    ``/proc/meminfo``); 3 GiB where that cannot be read (so the automatic cap is 1 GiB)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 3 * 2**30


def preload_images(cfg: Config, policy: Policy, tdata: TrainData,
                   cache: FeatureCache | None, quiet: bool = True) -> list[str]:
    """Hold the image streams batches will read in RAM when they fit the configured cap."""
    streams = image_streams(policy, cache)
    mib = cfg.train.preload_images_mib
    cap = available_memory_bytes() // 3 if mib is None else mib * 2**20
    if cap <= 0:
        return []
    t0 = time.perf_counter()
    if not tdata.preload_images(streams, cap):
        what = (f"a third of the available memory ({cap / 2**20:.0f} MiB)" if mib is None
                else f"train.preload_images_mib={mib}")
        _log(f"images {streams} exceed {what}: read through the store's chunk cache", quiet)
        return []
    _log(f"images {streams} held in RAM ({time.perf_counter() - t0:.1f}s)", quiet)
    return streams


def image_streams(policy: Policy, cache: FeatureCache | None) -> list[str]:
    """The image streams training batches read from the store: a baseline's own camera
    (``policy.image_streams``); MResT's wrist camera and, without the feature cache, its
    third-person camera."""
    own = getattr(policy, "image_streams", None)
    if own is not None:
        return list(own)
    return [s for s in (policy.wrist_stream, policy.tp_stream if cache is None else None) if s]


def train_step(policy: Policy, opt: torch.optim.Optimizer, batch: TrainBatch,
               params: list[torch.nn.Parameter], grad_clip: float,
               marks: list[float] | None = None, model: torch.nn.Module | None = None,
               loss_scale: float = 1.0) -> tuple[dict[str, float], torch.Tensor]:
    """Forward, backward, gradient clipping and AdamW on one batch -> (loss info, grad norm).

    ``params``: ``policy.trainable_parameters()``, listed once by the caller. ``marks``, if
    given, gets ``time.perf_counter()`` after the forward, the backward and the update (the
    throughput benchmark's breakdown times this very function). ``model``: the policy in
    DistributedDataParallel under torchrun, whose backward averages gradients over ranks;
    ``loss_scale`` weights this rank's loss in that mean (``distributed.loss_scales``).
    """
    loss, info = (policy if model is None else model)(batch)
    if loss_scale != 1.0:
        loss = loss * loss_scale
    _mark(marks)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    _mark(marks)
    gnorm = torch.nn.utils.clip_grad_norm_(params, grad_clip)
    opt.step()
    _mark(marks)
    return info, gnorm


def finetuned_backbone(cfg: Config, policy: Policy) -> list[torch.nn.Parameter]:
    """The VLM backbone's parameters while it is finetuned (``train.backbone_lr_scale``
    applies to them), else none."""
    if not cfg.vlm.finetune:
        return []
    return [p for p in policy.backbone.parameters() if p.requires_grad]


def warmup_steps(t: TrainConfig, steps_per_epoch: int, total_steps: int) -> int:
    """The warm-up's steps: ``warmup_epochs`` of them, shrunk in proportion when a time budget
    planned fewer than the configured ``total_steps`` (the schedule keeps its shape)."""
    configured = steps_per_epoch * t.epochs
    warm = t.warmup_epochs * steps_per_epoch
    return round(warm if total_steps >= configured else warm * total_steps / configured)


def _mark(marks: list[float] | None) -> None:
    if marks is not None:
        marks.append(time.perf_counter())


def train(cfg: Config, data: str | Path, out: str | Path, resume: bool = True,
          stop_after_epoch: int | None = None, quiet: bool = False,
          progress: bool = True,
          epoch_end: Callable[[int, Policy], None] | None = None) -> TrainResult:
    """Train (or resume) a run in ``out``; returns where the checkpoint is.

    ``stop_after_epoch`` ends the process early after that many epochs (as an interruption
    would), leaving a checkpoint that ``resume`` continues from as if nothing happened.
    ``epoch_end(epochs_done, policy)`` runs after each epoch's checkpoint (the paper's
    evaluation protocol hooks in here: ``mrest.eval.protocol.TrainingEvalProtocol``).

    Started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment), every process runs this
    on its share of each global batch (``mrest.train.distributed``); rank 0 alone writes the
    checkpoint, config, TensorBoard logs and progress, and runs ``epoch_end``.
    """
    t = cfg.train
    cfg.validate()
    check_device(t.device)
    ctx = init_from_env(t.device)
    ok = False
    try:
        res = _train(cfg, data, out, ctx, resume, stop_after_epoch, quiet, progress, epoch_end)
        ok = True
        return res
    finally:
        ctx.close(ok)


def _train(cfg: Config, data: str | Path, out: str | Path, ctx: DistContext, resume: bool,
           stop_after_epoch: int | None, quiet: bool, progress: bool,
           epoch_end: Callable[[int, Policy], None] | None) -> TrainResult:
    t = cfg.train
    started_s = time.perf_counter()
    quiet = quiet or not ctx.is_main
    if resume and ctx.is_main and _has_ckpt(Path(out) / "checkpoint"):
        check_resume(Path(out), cfg, data)
    threads = AdaptiveThreads() if t.num_threads == 0 else None
    if threads is not None:
        threads.update()
    elif t.num_threads:
        torch.set_num_threads(t.num_threads)
    ds, policy, vlm_build, tdata = setup(cfg, data, quiet)
    out = ctx.main_first(lambda: mark_if_new(out, "train"))
    policy.to(ctx.device if ctx.active else t.device)
    cache = open_cache(cfg, out, ds, policy, tdata, quiet, ctx)
    preload_images(cfg, policy, tdata, cache, quiet)
    scenes = ctx.broadcast(keypoint_scenes(cfg, policy, ds, tdata, quiet) if ctx.is_main
                           else None)
    scene_rng = torch.Generator().manual_seed(t.seed)

    steps_per_epoch = t.steps_per_epoch or len(
        tdata.epoch_batches(0, t.batch_size, t.rate_grouped, t.seed))
    configured_steps = steps_per_epoch * t.epochs
    ckpt_dir = out / "checkpoint"
    # rank 0 reads the resume state for everyone (its weights reach the others through DDP)
    state = ctx.broadcast(load_resume_state(ckpt_dir) if ctx.is_main and resume
                          and _has_ckpt(ckpt_dir) else None)
    # a budgeted run's plan (mrest.train.budget) outlives a restart, as its schedule does
    planned = (state or {}).get("planned_steps")
    total_steps = configured_steps if planned is None else min(configured_steps, int(planned))
    params = policy.trainable_parameters()
    opt = make_optimizer(params, t.lr, t.weight_decay, fused=t.fused_adamw,
                         scaled=finetuned_backbone(cfg, policy), lr_scale=t.backbone_lr_scale)
    budgeted = t.time_budget_s is not None or planned is not None
    sched = make_scheduler(opt, warmup_steps(t, steps_per_epoch, total_steps), total_steps,
                           movable=budgeted)
    # rank 0 alone saves, so it alone keeps the average (the others get its weights via DDP)
    ema = WeightEMA(params, t.ema_decay) if t.ema_decay > 0 and ctx.is_main else None
    start_epoch, step = 0, 0
    history: list[dict[str, float]] = []
    if state is not None:
        start_epoch, step, history = _restore(state, ckpt_dir if ctx.is_main else None,
                                              policy, opt, sched, ema)
        _log(f"resumed from {ckpt_dir} at epoch {start_epoch} (step {step})", quiet)
    budget = (StepBudget(t.time_budget_s, started_s, configured_steps, step)
              if t.time_budget_s is not None and planned is None else None)
    model = ctx.wrap(policy)
    group_of = item_groups(tdata.groups, len(tdata.sampler)) if ctx.active else None
    if ctx.is_main:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    _log(f"{len(tdata.episodes)} episodes, {tdata.num_items} control ticks, "
         f"{steps_per_epoch} steps/epoch x {t.epochs} epochs, batch {t.batch_size}, "
         f"{sum(p.numel() for p in policy.trainable_parameters()):,} trainable params", quiet)
    if ctx.active:
        _log(f"{ctx.world} processes ({ctx.backend}): each step's batch of {t.batch_size} is "
             "split across them", quiet)

    writer = _tensorboard(out / "tb") if ctx.is_main else None
    bar = _progress_bar(total_steps, step, progress and not quiet)
    last_loss, rate = float("nan"), 0.0
    epoch = start_epoch
    try:
        for epoch in range(start_epoch, t.epochs):
            policy.train()
            ctx.seed_epoch(t.seed, epoch)
            batches = tdata.epoch_batches(epoch, t.batch_size, t.rate_grouped, t.seed,
                                          steps_per_epoch)
            ep_losses, t0, n_samples = [], time.perf_counter(), 0
            for idx in batches:
                if step >= total_steps:  # a time budget's plan ends the run mid-epoch
                    break
                if threads is not None:
                    threads.update()
                share = step_share(ctx, idx, group_of, tdata.label_count,
                                   t.keypoint_scene_batch)
                batch = tdata.make_batch(share.indices, cache)
                if scenes is not None:
                    batch.scenes = scenes.batch(t.keypoint_scene_batch, scene_rng,
                                                share.scenes if ctx.active else None)
                    if not batch.scenes.instructions:  # this rank's share of scenes is empty
                        batch.scenes = None
                info, gnorm = train_step(policy, opt, batch, params, t.grad_clip,
                                         model=model, loss_scale=share.scale)
                sched.step()
                step += 1
                if ema is not None:
                    ema.update(step)
                if budget is not None and budget.window_ended(step, time.perf_counter()):
                    total_steps, sched = apply_plan(ctx, budget, t, sched, steps_per_epoch,
                                                    step, quiet)
                    if bar is not None:
                        bar.total = total_steps
                n_samples += len(idx)
                last_loss = global_loss(ctx, info["loss"], share.scale)
                ep_losses.append(last_loss)
                rate = n_samples / max(1e-9, time.perf_counter() - t0)
                if writer is not None and step % t.log_every_steps == 0:
                    for k, v in info.items():
                        writer.add_scalar(f"train/{k}", v, step)
                    writer.add_scalar("train/lr", sched.get_last_lr()[0], step)
                    writer.add_scalar("train/grad_norm", float(gnorm), step)
                    writer.add_scalar("train/samples_per_s", rate, step)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(epoch=epoch + 1, loss=f"{last_loss:.4f}",
                                    samples_s=f"{rate:.0f}")
            # an epoch's own seconds survive a resume (history is in the checkpoint), so a run
            # killed and continued still reports what its training cost
            if not ep_losses:  # a resumed run whose plan was already complete
                break
            history.append({"epoch": epoch + 1, "loss": float(np.mean(ep_losses)),
                            "samples_per_s": rate, "seconds": time.perf_counter() - t0,
                            "steps": len(ep_losses)})
            if writer is not None:
                writer.add_scalar("epoch/loss", history[-1]["loss"], epoch + 1)
            done = epoch + 1
            last = done == t.epochs or step >= total_steps
            if ctx.is_main and (done % t.ckpt_every_epochs == 0 or last
                                or done == stop_after_epoch):
                _save(ckpt_dir, policy, cfg, vlm_build, ds, done, step, history, opt, sched,
                      ema, planned_steps(budget, planned))
            if epoch_end is not None and ctx.is_main:
                with ema.averaged() if ema is not None else contextlib.nullcontext():
                    epoch_end(done, policy)
            if last or (stop_after_epoch is not None and done >= stop_after_epoch):
                break
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        if threads is not None:
            threads.restore()
    if ctx.is_main and not _has_ckpt(ckpt_dir):  # zero epochs: still leave a loadable policy
        _save(ckpt_dir, policy, cfg, vlm_build, ds, start_epoch, step, history, opt, sched,
              ema, planned_steps(budget, planned))
    epochs_done = history[-1]["epoch"] if history else start_epoch
    if threads is not None:
        _log(f"intra-op threads by idle cores (train.num_threads=0): {threads.changes}", quiet)
    if budget is not None and budget.planned is not None:
        _log(f"time budget: {step} steps in {time.perf_counter() - started_s:.0f} s of "
             f"{t.time_budget_s:.0f} s ({budget.plans} plans)", quiet)
    _log(f"checkpoint {ckpt_dir} (epoch {epochs_done}, loss {last_loss:.4f})", quiet)
    return TrainResult(out=out, checkpoint=ckpt_dir, epochs_done=int(epochs_done), steps=step,
                       last_loss=last_loss, samples_per_s=rate, history=history,
                       rank=ctx.rank, steps_per_epoch=steps_per_epoch)


# ------------------------------------------------------------------------------ helpers

RESUME_MAY_CHANGE = frozenset({
    "preset", "vlm.path", "train.epochs", "train.ckpt_every_epochs", "train.log_every_steps",
    "train.num_threads", "train.device", "train.preload_images_mib", "train.cache_dir",
    "train.fused_adamw", "train.time_budget_s"})
"""Config fields a resumed run may change (how long, where, how fast); any other difference
from the checkpoint's config makes the old state meaningless for the new run."""


def check_device(device: str) -> None:
    """Refuse a ``train.device`` this machine does not have (one line, no traceback)."""
    kind = str(device).split(":")[0]
    ok = {"cpu": lambda: True, "cuda": torch.cuda.is_available,
          "mps": lambda: bool(getattr(torch.backends, "mps", None)
                              and torch.backends.mps.is_available()),
          "xpu": lambda: bool(getattr(torch, "xpu", None) and torch.xpu.is_available())}
    if kind not in ok or not ok[kind]():
        raise ConfigError(f"train.device={device!r}: this machine has no such device "
                          f"(torch.cuda.is_available() = {torch.cuda.is_available()}); use "
                          "--set train.device=cpu")
    if kind == "cuda" and ":" in str(device) and int(str(device).split(":")[1]) >= \
            torch.cuda.device_count():
        raise ConfigError(f"train.device={device!r}: only {torch.cuda.device_count()} CUDA "
                          "device(s)")


def check_resume(out: Path, cfg: Config, data: str | Path) -> None:
    """Refuse to resume the run in ``out`` on another dataset or with a config it cannot
    continue (:data:`RESUME_MAY_CHANGE` lists what may change), naming the difference."""
    from mrest.checkpoints.store import CheckpointError, read_document

    hint = ("pass --no-resume (mrest train) or --fresh (mrest quickstart) to start over, or "
            "use a new --out")
    try:
        doc = read_document(out / "checkpoint")
    except CheckpointError as e:
        raise CheckpointError(f"cannot resume {str(out)!r}: {e}; {hint}") from None
    old_data = (doc.get("progress") or {}).get("dataset")
    if old_data and Path(old_data) != Path(data).resolve():
        raise CheckpointError(f"--out {str(out)!r} holds a run trained on dataset {old_data!r}, "
                              f"not {str(Path(data).resolve())!r}; {hint}")
    try:
        old = flat_fields(Config.from_dict(doc.get("config", {})).to_dict())
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"cannot resume {str(out)!r}: its config is unreadable ({e}); "
                              f"{hint}") from None
    new = flat_fields(cfg.to_dict())
    # a field the run's own config does not record was added to mrest after it trained; its
    # value then is whatever the preset gives now (a new section's sizes), not a change
    recorded = set(flat_fields(doc.get("config", {})))
    diffs = [f"{k}: {old.get(k)!r} -> {new[k]!r}" for k in sorted(new)
             if k not in RESUME_MAY_CHANGE and k in recorded and old.get(k) != new[k]]
    if diffs:
        more = f" (+{len(diffs) - 3} more)" if len(diffs) > 3 else ""
        raise CheckpointError(f"--out {str(out)!r} holds a run with a different config "
                              f"({'; '.join(diffs[:3])}{more}); {hint}")


def _has_ckpt(d: Path) -> bool:
    try:
        find_checkpoint(d)
        return True
    except ValueError:
        return False


def apply_plan(ctx: DistContext, budget: StepBudget, t: TrainConfig,
               sched: torch.optim.lr_scheduler.LambdaLR, steps_per_epoch: int, step: int,
               quiet: bool) -> tuple[int, torch.optim.lr_scheduler.LambdaLR]:
    """The time budget's plan at ``step``: (the run's step count, its schedule, moved to it
    when the count changed). Every rank takes rank 0's plan, so all of them stop together."""
    now = time.perf_counter()
    first = budget.planned is None
    total = int(ctx.broadcast(budget.propose(step, now) if ctx.is_main else None))
    if not budget.accept(total):
        return total, sched
    if first:
        configured = steps_per_epoch * t.epochs
        _log(f"time budget {t.time_budget_s:.0f} s (train.time_budget_s), "
             f"{now - budget.started_s:.0f} s spent: {budget.steps_per_s:.1f} steps/s, so "
             f"{total} of the configured {configured} steps "
             f"({total / max(1, steps_per_epoch):.2f} of {t.epochs} epochs); re-planned as "
             "the rate changes", quiet)
    warm = warmup_steps(t, steps_per_epoch, total) if first else None
    return total, move_horizon(sched, step, total, warm)


def planned_steps(budget: StepBudget | None, resumed_plan: int | None) -> int | None:
    """The plan the resume state keeps: this process's, or the one it resumed with."""
    return resumed_plan if budget is None else budget.planned


def _save(ckpt_dir: Path, policy: Policy, cfg: Config, vlm_build: dict[str, Any],
          ds: Dataset, epoch: int, step: int, history: list[dict[str, float]],
          opt: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.LRScheduler,
          ema: WeightEMA | None = None, planned: int | None = None) -> None:
    """The checkpoint: the weights evaluation uses (with ``ema``, the average) and the resume
    state (with ``ema``, also the online weights the optimiser is moving; with a time budget,
    the step count it planned)."""
    resume_state = {
        "epoch": epoch, "step": step, "planned_steps": planned,
        "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "history": [dict(h) for h in history],
    }
    progress = {"epoch": epoch, "step": step, "planned_steps": planned, "history": history,
                "dataset": str(Path(ds.path).resolve())}
    if ema is None:
        save_checkpoint(ckpt_dir, policy, cfg, vlm_build, ds.suite, progress, resume_state)
        return
    with ema.averaged() as online:
        resume_state["ema_online"] = [o.cpu() for o in online]
        save_checkpoint(ckpt_dir, policy, cfg, vlm_build, ds.suite, progress, resume_state)


def _restore(state: dict[str, Any], ckpt_dir: Path | None, policy: Policy,
             opt: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.LRScheduler,
             ema: WeightEMA | None = None) -> tuple[int, int, list[dict[str, float]]]:
    """Continue from ``state``; the weights from ``ckpt_dir`` (None: they come from rank 0)."""
    from mrest.checkpoints.store import load_weights

    if ckpt_dir is not None:
        policy.load_state_dict(load_weights(ckpt_dir), strict=False)
    if ema is not None:
        if "ema_online" not in state:
            raise ValueError("the resume state has no online weights for train.ema_decay: "
                             "the checkpoint was not written by an averaging run")
        ema.restore(state["ema_online"])
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    if state.get("cuda_rng") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda_rng"])
    return int(state["epoch"]), int(state["step"]), list(state.get("history", []))


def _tensorboard(logdir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency; stay usable without it
        return None
    return SummaryWriter(str(logdir))


def _progress_bar(total: int, initial: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True)
