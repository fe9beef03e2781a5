"""Data-parallel training under ``torchrun``: one process per device, one global batch per step.

``torchrun --nproc_per_node N -m mrest train ...`` starts N copies of ``mrest train``; each finds
``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` in its environment (:func:`init_from_env`) and joins one
process group (NCCL when ``train.device`` is CUDA, each rank on ``cuda:LOCAL_RANK``; gloo on
CPUs). Without those variables, or with ``WORLD_SIZE=1``, nothing here does anything and
training is the one-process loop.

The rule (``train.batch_size`` is the *global* batch, whatever the number of processes):

* every rank draws the same epoch batches from the same seed (``TrainData.epoch_batches``);
* each global batch is cut into ``W`` contiguous, disjoint parts at mid-tick group boundaries,
  balanced by item count (:func:`split_batch`); rank ``r`` computes part ``r``;
* rank ``r`` scales its loss by ``W * c_r / C`` (:func:`loss_scales`), ``c_r`` the action labels
  its behaviour-cloning loss averages over and ``C`` their sum, so DDP's mean of gradients is
  the gradient of the loss over the whole global batch, as one process computes it: exactly
  for the behaviour-cloning term (the action loss is a mean over labels); the auxiliary
  keypoint terms (means over slow / mid rows and static scenes) get the same weight, which
  is their share only approximately;
* one optimiser step per global batch, so steps per epoch, warm-up and cosine schedule are
  those of the one-process run with the same config.

So N processes train the same model as one process with the same config, N times the devices
(``tests/train/test_distributed.py`` checks the parameters against one process, with dropout,
augmentation and crop draws off, since those random draws are per rank).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import TypeVar

import numpy as np
import torch

from mrest.errors import ConfigError

T = TypeVar("T")

TIMEOUT_ENV = "MREST_DIST_TIMEOUT_MIN"
"""Minutes a rank waits at a collective (rank 0 building static scenes or evaluating at an
epoch end keeps the others waiting); default :data:`DEFAULT_TIMEOUT_MIN`."""
DEFAULT_TIMEOUT_MIN = 120


@dataclass
class DistContext:
    """This process's place in the job (one process: rank 0 of 1, no process group)."""

    rank: int = 0
    local_rank: int = 0
    world: int = 1
    device: str = "cpu"
    backend: str | None = None
    owns_group: bool = False
    """Whether :func:`init_from_env` created the process group (and :meth:`close` ends it)."""

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that writes checkpoints, logs and config, and evaluates."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1

    def barrier(self) -> None:
        if self.active:
            if self.backend == "nccl":
                torch.distributed.barrier(device_ids=[torch.device(self.device).index or 0])
            else:
                torch.distributed.barrier()

    def broadcast(self, obj: T) -> T:
        """Rank 0's ``obj`` on every rank (pickled over the process group: run-time objects
        only, never a file)."""
        if not self.active:
            return obj
        box = [obj if self.is_main else None]
        torch.distributed.broadcast_object_list(box, src=0, device=self._comm_device())
        return box[0]  # type: ignore[return-value]

    def main_first(self, fn: Callable[[], T]) -> T:
        """``fn()`` on rank 0, then on the others once rank 0 is done (files it makes)."""
        out = fn() if self.is_main else None
        self.barrier()
        if not self.is_main:
            out = fn()
        return out  # type: ignore[return-value]

    def sum(self, value: float) -> float:
        """Sum of ``value`` over the ranks."""
        if not self.active:
            return value
        x = torch.tensor([value], dtype=torch.float64, device=self._comm_device())
        torch.distributed.all_reduce(x)
        return float(x.item())

    def seed_epoch(self, seed: int, epoch: int) -> None:
        """Per-rank random draws (dropout, augmentation, crop offsets) for ``epoch``: each
        rank its own stream, a function of (seed, epoch, rank) only, so a resumed run draws
        what the uninterrupted one did. One process keeps its single stream (no reseed)."""
        if self.active:
            torch.manual_seed((seed * 1_000_003 + epoch) * 1_009 + self.rank + 1)

    def wrap(self, module: torch.nn.Module) -> torch.nn.Module:
        """``module`` in DistributedDataParallel (rank 0's weights broadcast to all), or as
        it is for one process. Parameters without gradients (the frozen VLM) are left out by
        DDP; parts a batch does not use (a zero-weight loss head, a stage without input)
        are allowed (``find_unused_parameters``)."""
        if not self.active:
            return module
        import inspect

        from torch.nn.parallel import DistributedDataParallel

        # buffers (normaliser statistics) are the same on every rank: synced once, at init
        # (``forward_sync_buffers`` replaces ``broadcast_buffers`` in newer torch)
        sync = ("forward_sync_buffers" if "forward_sync_buffers" in
                inspect.signature(DistributedDataParallel).parameters else "broadcast_buffers")
        return DistributedDataParallel(module, device_ids=None, find_unused_parameters=True,
                                       **{sync: False})

    def close(self, ok: bool = True) -> None:
        """End the process group this context made (after a barrier when all went well)."""
        if self.owns_group and torch.distributed.is_initialized():
            if ok:
                self.barrier()
            torch.distributed.destroy_process_group()
            self.owns_group = False

    def _comm_device(self) -> torch.device:
        return torch.device(self.device) if self.backend == "nccl" else torch.device("cpu")


def env_world() -> tuple[int, int, int]:
    """(rank, local rank, world size) from torchrun's environment; (0, 0, 1) outside it."""

    def num(name: str, default: int) -> int:
        v = os.environ.get(name)
        try:
            return default if v in (None, "") else int(v)  # type: ignore[arg-type]
        except ValueError:
            raise ConfigError(f"environment variable {name}={v!r} is not an integer") from None
    world = num("WORLD_SIZE", 1)
    rank = num("RANK", 0)
    local = num("LOCAL_RANK", 0)  # a launcher of one process per node may not set it
    if world < 1 or not 0 <= rank < world:
        raise ConfigError(f"RANK={rank} and WORLD_SIZE={world} from the environment do not fit")
    return rank, local, world


def init_from_env(device: str) -> DistContext:
    """Join the job torchrun started (``WORLD_SIZE`` > 1), or a one-process context.

    ``device`` is ``train.device``: "cuda" (any index) puts each rank on ``cuda:LOCAL_RANK``
    with NCCL; anything else runs gloo on that device. A process group that already exists
    (the caller made it) is used as it is, and left for the caller to end."""
    dist = torch.distributed
    rank, local, world = env_world()
    joined = dist.is_available() and dist.is_initialized()
    if joined:
        rank, world = dist.get_rank(), dist.get_world_size()
    if world == 1:
        return DistContext(device=device)
    if not dist.is_available():
        raise ConfigError(f"WORLD_SIZE={world}, but this torch build has no torch.distributed")
    cuda = str(device).split(":")[0] == "cuda"
    if cuda:
        if local >= torch.cuda.device_count():
            raise ConfigError(f"LOCAL_RANK={local}, but this machine has "
                              f"{torch.cuda.device_count()} CUDA device(s): start at most that "
                              "many processes per node (torchrun --nproc_per_node)")
        torch.cuda.set_device(local)
        device = f"cuda:{local}"
    backend = "nccl" if cuda else "gloo"
    if joined:
        backend = str(dist.get_backend())
    else:
        missing = [v for v in ("MASTER_ADDR", "MASTER_PORT") if not os.environ.get(v)]
        if missing:
            raise ConfigError(f"WORLD_SIZE={world} but {' and '.join(missing)} unset: start "
                              "the processes with torchrun (docs/distributed.md)")
        try:
            minutes = float(os.environ.get(TIMEOUT_ENV) or DEFAULT_TIMEOUT_MIN)
        except ValueError:
            raise ConfigError(f"{TIMEOUT_ENV}={os.environ[TIMEOUT_ENV]!r} is not a number of "
                              "minutes") from None
        dist.init_process_group(backend, timeout=timedelta(minutes=minutes))
    return DistContext(rank=rank, local_rank=local, world=world, device=device,
                       backend=backend, owns_group=not joined)


# ---------------------------------------------------------------------------- the batch rule

def item_groups(groups: Sequence[np.ndarray], num_items: int) -> np.ndarray:
    """(num_items,) group id of every item (-1: in no group), from ``TrainData.groups``."""
    out = np.full(num_items, -1, dtype=np.int64)
    for g, members in enumerate(groups):
        out[members] = g
    return out


def split_batch(indices: Sequence[int], group_of: np.ndarray, world: int) -> list[list[int]]:
    """A global batch -> ``world`` contiguous, disjoint parts that together are the batch.

    Cuts fall at mid-tick group boundaries (a wrist frame passes the CNN on one rank), each as
    near as the groups allow to an equal share of items; where the batch has fewer groups than
    ranks, cuts fall inside groups, and where it has fewer items than ranks, the last parts
    are empty (:func:`loss_scales` gives them weight 0)."""
    idx = [int(i) for i in indices]
    n = len(idx)
    gid = group_of[np.asarray(idx, dtype=np.int64)]
    cand = [j for j in range(1, n) if gid[j] != gid[j - 1]]  # cut positions between groups
    if len(cand) < world - 1:
        cand = list(range(1, n))
    need = min(world - 1, len(cand))
    cuts, pos = [0], 0
    for k in range(1, need + 1):
        target = cuts[-1] + (n - cuts[-1]) / (world - k + 1)  # even share of what is left
        window = cand[pos:len(cand) - (need - k)]              # leave a cut for each later part
        j = min(range(len(window)), key=lambda i: (abs(window[i] - target), window[i]))
        cuts.append(window[j])
        pos += j + 1
    cuts += [n] * (world - need)
    return [idx[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def loss_scales(counts: Sequence[int]) -> list[float]:
    """Per-rank loss factors ``W * c_r / C``: with DDP's mean of gradients, the gradient of the
    mean over all ``C`` labels of the global batch."""
    total = sum(counts)
    w = len(counts)
    return [w * c / total if total else 0.0 for c in counts]


def share_bounds(counts: Sequence[int], n: int) -> list[tuple[int, int]]:
    """``n`` rows (a static-scene batch) cut in proportion to ``counts``: (start, stop) per rank."""
    total = sum(counts)
    cum = np.cumsum([0, *counts])
    edges = [round(n * c / total) if total else 0 for c in cum]
    return list(zip(edges[:-1], edges[1:], strict=True))


@dataclass
class StepShare:
    """What one rank computes of one global step."""

    indices: list[int]
    """Items of this rank's part (one item of the batch with scale 0 where the part is empty:
    every rank must run the step)."""
    scale: float
    """Loss factor (:func:`loss_scales`)."""
    scenes: tuple[int, int]
    """This rank's rows of the step's static-scene batch."""


def step_share(ctx: DistContext, indices: Sequence[int], group_of: np.ndarray | None,
               label_count: Callable[[Sequence[int]], int], scene_batch: int) -> StepShare:
    """This rank's share of one global batch (the whole batch for one process)."""
    if not ctx.active:
        return StepShare(list(indices), 1.0, (0, scene_batch))
    assert group_of is not None
    parts = split_batch(indices, group_of, ctx.world)
    counts = [label_count(p) if p else 0 for p in parts]
    mine = parts[ctx.rank]
    return StepShare(mine or [int(indices[0])], loss_scales(counts)[ctx.rank],
                     share_bounds(counts, scene_batch)[ctx.rank])


def describe(ctx: DistContext) -> str:
    return (f"{ctx.world} processes ({ctx.backend}, rank 0 on {ctx.device}): each step's global "
            "batch is split across them")


def global_loss(ctx: DistContext, loss: float, scale: float) -> float:
    """The global batch's loss from every rank's own (weighted as the gradients are)."""
    if not ctx.active:
        return loss
    return ctx.sum(loss * scale) / ctx.world
