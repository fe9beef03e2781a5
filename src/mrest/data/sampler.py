"""Training samples from the multi-rate store, picked by the schedule rule.

One item per control tick (tick of the last, fastest stage) of every selected episode. What each
stage sees is computed once per episode with :func:`mrest.schedule.schedule_episode` (the rule is
never re-implemented here) and then *resolved along the chain*: the control tick reads its own
streams and the latest available output of its upstream stage; that upstream tick read its own
streams and the latest available output of *its* upstream, and so on.
So an item holds exactly the samples a deployed policy would have used for that action.

Loading (``load=True``) goes through :class:`mrest.data.store.Dataset`, which decodes each chunk
once and caches it; a batch fetch (``__getitems__``) reads every distinct frame of a batch once.
:func:`rate_grouped_batches` / :class:`RateGroupedBatchSampler` put all control ticks that share
one upstream (camera-stage) tick into the same batch, so that frame is decoded once per group.

Item layout (``numpy`` / Python scalars; ``W`` = the stage's window for that stream)::

    episode, tick, t_ns, instruction, task
    action_idx: int (-1 = no action recorded yet), action_missing: bool, action: (A,) if load
    stages[name]:
        tick: int            tick index of that stage whose output the control tick uses (-1)
        tick_ns: int         its tick time (-1 where missing)
        missing: bool        no output of this stage was available yet
        stream_idx[s]:       (W,) int64 sample indices, oldest first, -1 = missing
        stream_missing[s]:   (W,) bool
        staleness_ns[s]:     int, stage tick - capture time of the latest sample (-1 = missing)
        age_ns[s]:           int, control tick - capture time (what the action really sees)
        upstream_tick[u], upstream_missing[u]
        streams[s]:          (W, *shape) samples if load (zeros where missing)
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from mrest.data.store import Dataset
from mrest.policy_api import StageInputs
from mrest.schedule import MISSING, EpisodeSchedule, latest_at_or_before, schedule_episode
from mrest.streams import StageSpec, StreamKind, validate_stages

__all__ = ["MultiRateBatch", "MultiRateSampler", "RateGroupedBatchSampler", "ResolvedStage",
           "collate_multirate", "rate_grouped_batches"]


@dataclass
class ResolvedStage:
    """One stage as seen from each control tick of an episode (all arrays have K rows)."""

    tick: np.ndarray
    """(K,) int64 index of this stage's tick used by the control tick, -1 = none yet."""
    tick_ns: np.ndarray
    """(K,) int64 that tick's time, -1 where missing."""
    stream_idx: dict[str, np.ndarray] = field(default_factory=dict)
    """stream -> (K, W) int64 sample indices, -1 = missing (also when the stage is missing)."""
    staleness_ns: dict[str, np.ndarray] = field(default_factory=dict)
    """stream -> (K,) int64 stage tick - capture time, -1 = missing."""
    age_ns: dict[str, np.ndarray] = field(default_factory=dict)
    """stream -> (K,) int64 control tick - capture time, -1 = missing."""
    upstream_tick: dict[str, np.ndarray] = field(default_factory=dict)
    """upstream stage -> (K,) int64 tick index of the upstream output used, -1 = none."""


def _take(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``a[rows]`` with ``-1`` rows giving ``-1`` (``a`` int64, any trailing shape)."""
    out = np.full((rows.shape[0], *a.shape[1:]), MISSING, dtype=np.int64)
    ok = rows >= 0
    out[ok] = a[rows[ok]]
    return out


def resolve_chain(stages: Sequence[StageSpec], sched: EpisodeSchedule,
                  stream_times: dict[str, np.ndarray]) -> dict[str, ResolvedStage]:
    """Follow upstream links from every control tick back through the chain."""
    control = stages[-1]
    by_name = {s.name: s for s in stages}
    ctrl_ticks = sched[control.name].tick_ns
    k = np.arange(len(ctrl_ticks), dtype=np.int64)
    rows: dict[str, np.ndarray] = {control.name: k}  # stage -> (K,) its tick index per item
    order = [control.name]
    for name in order:  # breadth-first from the control stage towards the slow stage
        for up in by_name[name].upstream:
            rows[up] = _take(sched[name].upstream_tick[up], rows[name])
            order.append(up)
    out: dict[str, ResolvedStage] = {}
    for name in order:
        picks, r = sched[name], rows[name]
        res = ResolvedStage(tick=r, tick_ns=_take(picks.tick_ns, r))
        for s in by_name[name].streams:
            idx = _take(picks.stream_idx[s], r)                 # (K, W)
            res.stream_idx[s] = idx
            res.staleness_ns[s] = _take(picks.stream_staleness_ns[s], r)
            last = idx[:, -1]
            age = np.full(last.shape, MISSING, dtype=np.int64)
            ok = last >= 0
            age[ok] = ctrl_ticks[ok] - stream_times[s][last[ok]]
            res.age_ns[s] = age
        for up in by_name[name].upstream:
            res.upstream_tick[up] = rows[up]
        out[name] = res
    return out


def _check_chain(stages: Sequence[StageSpec]) -> None:
    """Each stage must feed exactly one later stage, ending in the control stage (a tree)."""
    if not stages:
        raise ValueError("need at least one stage")
    validate_stages(list(stages))
    consumers: dict[str, list[str]] = {s.name: [] for s in stages}
    for s in stages:
        for up in s.upstream:
            consumers[up].append(s.name)
    for s in stages[:-1]:
        if len(consumers[s.name]) != 1:
            raise ValueError(
                f"stage {s.name!r} feeds {consumers[s.name] or 'no stage'}; the sampler needs "
                "every non-control stage to feed exactly one later stage")


class MultiRateSampler(torch.utils.data.Dataset):
    """A torch Dataset with one item per control tick of every selected episode."""

    def __init__(self, dataset: Dataset | str | os.PathLike, stages: Sequence[StageSpec],
                 split: str | Sequence[str] | None = None, load: bool = False,
                 action_stream: str | None = None):
        self.ds = dataset if isinstance(dataset, Dataset) else Dataset.open(dataset,
                                                                            validate=False)
        self.stages = tuple(stages)
        _check_chain(self.stages)
        validate_stages(list(self.stages), self.ds.streams)
        self.load = load
        self.action_stream = action_stream or self._find_action_stream()
        self.episodes = self.ds.episodes_in_split(split)
        self._slot = {ep: i for i, ep in enumerate(self.episodes)}
        self._resolved: list[dict[str, ResolvedStage]] = []
        self._action_idx: list[np.ndarray] = []
        self._ctrl_ns: list[np.ndarray] = []
        for ep in self.episodes:
            res, act, ctrl = self._precompute(ep)
            self._resolved.append(res)
            self._action_idx.append(act)
            self._ctrl_ns.append(ctrl)
        counts = np.array([len(a) for a in self._action_idx], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(counts)])  # item -> (episode slot, tick)

    # -- precomputation
    def _find_action_stream(self) -> str | None:
        acts = [n for n, s in self.ds.streams.items() if s.kind == StreamKind.ACTION]
        if len(acts) > 1:
            raise ValueError(f"several action streams {acts}; pass action_stream=")
        return acts[0] if acts else None

    def episode_schedule(self, episode: int) -> EpisodeSchedule:
        """The schedule rule applied to one stored episode (for cross-checks with eval/runtime)."""
        needed = {s for st in self.stages for s in st.streams}
        times = {s: self.ds.times(episode, s) for s in needed}
        return schedule_episode(self.stages, times, self.ds.episodes[episode].t_end_ns)

    def _precompute(self, ep: int) -> tuple[dict[str, ResolvedStage], np.ndarray, np.ndarray]:
        needed = {s for st in self.stages for s in st.streams}
        times = {s: np.asarray(self.ds.times(ep, s)) for s in needed}
        sched = schedule_episode(self.stages, times, self.ds.episodes[ep].t_end_ns)
        res = resolve_chain(self.stages, sched, times)
        ctrl = sched[self.stages[-1].name].tick_ns
        if self.action_stream is None:
            act = np.full(ctrl.shape, MISSING, dtype=np.int64)
        else:
            act = np.asarray(latest_at_or_before(self.ds.times(ep, self.action_stream), ctrl),
                             dtype=np.int64)
        return res, act, ctrl

    def action_index(self, index: int) -> int:
        """Sample index of the action label of item ``index`` (-1 = no action recorded yet)."""
        slot, k = self._locate_slot(index)
        return int(self._action_idx[slot][k])

    def resolved(self, episode: int) -> dict[str, ResolvedStage]:
        """Per-stage picks of every control tick of a (selected) stored episode."""
        if episode not in self._slot:
            raise KeyError(f"episode {episode} is not selected (split filter)")
        return self._resolved[self._slot[episode]]

    # -- indexing
    def __len__(self) -> int:
        return int(self._offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """Item index -> (episode index in the store, control tick index)."""
        slot, k = self._locate_slot(index)
        return self.episodes[slot], k

    def _locate_slot(self, index: int) -> tuple[int, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"item {index} out of range [0, {len(self)})")
        slot = int(np.searchsorted(self._offsets, index, side="right")) - 1
        return slot, int(index - self._offsets[slot])

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """Items of a batch; with ``load`` every distinct frame of the batch is read once."""
        items = [self._item_indices(int(i)) for i in indices]
        if self.load:
            self._load_into(items)
        return items

    def _item_indices(self, index: int) -> dict[str, Any]:
        slot, k = self._locate_slot(index)
        ep = self.episodes[slot]
        info = self.ds.episodes[ep]
        a = int(self._action_idx[slot][k])
        item: dict[str, Any] = {
            "episode": ep, "tick": k, "t_ns": int(self._ctrl_ns[slot][k]),
            "instruction": info.instruction, "task": info.task,
            "action_idx": a, "action_missing": a < 0, "stages": {},
        }
        for st in self.stages:
            r = self._resolved[slot][st.name]
            tick = int(r.tick[k])
            item["stages"][st.name] = {
                "tick": tick, "tick_ns": int(r.tick_ns[k]), "missing": tick < 0,
                "stream_idx": {s: r.stream_idx[s][k] for s in st.streams},
                "stream_missing": {s: r.stream_idx[s][k] < 0 for s in st.streams},
                "staleness_ns": {s: int(r.staleness_ns[s][k]) for s in st.streams},
                "age_ns": {s: int(r.age_ns[s][k]) for s in st.streams},
                "upstream_tick": {u: int(r.upstream_tick[u][k]) for u in st.upstream},
                "upstream_missing": {u: bool(r.upstream_tick[u][k] < 0) for u in st.upstream},
            }
        return item

    def _load_into(self, items: list[dict[str, Any]]) -> None:
        # (episode, stream) -> rows to read; one store read per pair for the whole batch.
        wanted: dict[tuple[int, str], list[np.ndarray]] = {}
        for it in items:
            for st in self.stages:
                for s, idx in it["stages"][st.name]["stream_idx"].items():
                    wanted.setdefault((it["episode"], s), []).append(idx)
            if self.action_stream is not None:
                wanted.setdefault((it["episode"], self.action_stream), []).append(
                    np.array([it["action_idx"]], dtype=np.int64))
        frames: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}
        for key, idx_list in wanted.items():
            uniq = np.unique(np.concatenate(idx_list))          # sorted, may start with -1
            frames[key] = (uniq, self.ds.read(key[0], key[1], uniq))
        for it in items:
            for st in self.stages:
                d = it["stages"][st.name]
                d["streams"] = {}
                for s, idx in d["stream_idx"].items():
                    uniq, data = frames[(it["episode"], s)]
                    d["streams"][s] = data[np.searchsorted(uniq, idx)]   # (W, *shape)
            if self.action_stream is not None:
                uniq, data = frames[(it["episode"], self.action_stream)]
                it["action"] = data[np.searchsorted(uniq, it["action_idx"])]

    # -- rate-aware grouping
    def groups(self, stage: str | None = None) -> list[np.ndarray]:
        """Item indices grouped by (episode, tick of ``stage``), in item order.

        ``stage`` defaults to the control stage's upstream (the camera / mid stage): all control
        ticks that read the same mid tick form one group, so the wrist frame is decoded once.
        Control ticks where that stage has no output yet form one group per episode.
        """
        ctrl = self.stages[-1]
        if stage is None:
            stage = ctrl.upstream[0] if ctrl.upstream else ctrl.name
        if stage not in {s.name for s in self.stages}:
            raise ValueError(f"unknown stage {stage!r}")
        out: list[np.ndarray] = []
        for slot in range(len(self.episodes)):
            tick = self._resolved[slot][stage].tick           # (K,)
            base = int(self._offsets[slot])
            # ticks are non-decreasing along the episode, so groups are contiguous runs
            cuts = np.flatnonzero(np.diff(tick)) + 1
            out.extend(base + run for run in np.split(np.arange(tick.size), cuts) if run.size)
        return out


def rate_grouped_batches(groups: Sequence[np.ndarray], batch_size: int, shuffle: bool = True,
                         seed: int = 0, drop_last: bool = False) -> list[list[int]]:
    """Pack whole groups into batches of at most ``batch_size`` items (shuffled over groups).

    A group larger than ``batch_size`` is split into consecutive pieces.
    """
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    order = np.arange(len(groups))
    if shuffle:
        np.random.default_rng(seed).shuffle(order)
    batches: list[list[int]] = []
    cur: list[int] = []
    for g in order:
        members = [int(i) for i in groups[g]]
        for j in range(0, len(members), batch_size):
            piece = members[j:j + batch_size]
            if len(cur) + len(piece) > batch_size:
                batches.append(cur)
                cur = []
            cur.extend(piece)
    if cur and not (drop_last and len(cur) < batch_size):
        batches.append(cur)
    return batches


class RateGroupedBatchSampler(torch.utils.data.Sampler[list[int]]):
    """Batch sampler over :meth:`MultiRateSampler.groups`; call ``set_epoch`` to reshuffle."""

    def __init__(self, sampler: MultiRateSampler, batch_size: int, shuffle: bool = True,
                 seed: int = 0, drop_last: bool = False, stage: str | None = None):
        self.groups = sampler.groups(stage)
        self.batch_size, self.shuffle, self.seed, self.drop_last = (batch_size, shuffle, seed,
                                                                    drop_last)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _batches(self) -> list[list[int]]:
        return rate_grouped_batches(self.groups, self.batch_size, self.shuffle,
                                    self.seed + self.epoch, self.drop_last)

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self._batches())

    def __len__(self) -> int:
        return len(self._batches())


# ------------------------------------------------------------------------------------ collate

@dataclass
class MultiRateBatch:
    """A collated batch: per-stage :class:`StageInputs` plus labels and bookkeeping.

    ``inputs[stage].upstream`` is left empty: in training the policy computes upstream outputs
    itself from the upstream stage's inputs (``upstream_missing`` is filled).
    """

    inputs: dict[str, StageInputs]
    """stage -> its inputs; ``streams[s]`` is (B, W, *shape) when the sampler loads arrays."""
    stage_tick: dict[str, torch.Tensor]
    """stage -> (B,) long tick index used (-1 = missing)."""
    stage_missing: dict[str, torch.Tensor]
    """stage -> (B,) bool, no output of that stage available yet."""
    staleness_ns: dict[str, dict[str, torch.Tensor]]
    """stage -> stream -> (B,) long, stage tick - capture time (-1 = missing)."""
    age_ns: dict[str, dict[str, torch.Tensor]]
    """stage -> stream -> (B,) long, control tick - capture time (-1 = missing)."""
    action: torch.Tensor | None
    """(B, A) float32 action label (zeros where missing); None without ``load``."""
    action_missing: torch.Tensor
    """(B,) bool, no action recorded at or before the control tick."""
    episode: torch.Tensor
    """(B,) long store episode index."""
    tick: torch.Tensor
    """(B,) long control tick index."""
    t_ns: torch.Tensor
    """(B,) long control tick time."""
    instruction: list[str]

    def to(self, device: torch.device | str) -> MultiRateBatch:
        for si in self.inputs.values():
            si.streams = {k: v.to(device) for k, v in si.streams.items()}
            si.stream_missing = {k: v.to(device) for k, v in si.stream_missing.items()}
            si.upstream_missing = {k: v.to(device) for k, v in si.upstream_missing.items()}
        if self.action is not None:
            self.action = self.action.to(device)
        self.action_missing = self.action_missing.to(device)
        return self


def _long(values: list[int]) -> torch.Tensor:
    return torch.as_tensor(np.asarray(values, dtype=np.int64))


def collate_multirate(items: list[dict[str, Any]]) -> MultiRateBatch:
    """Stack sampler items into a :class:`MultiRateBatch` (use as a DataLoader ``collate_fn``)."""
    instr = [it["instruction"] for it in items]
    inputs: dict[str, StageInputs] = {}
    tick, missing, stale, age = {}, {}, {}, {}
    for name, d0 in items[0]["stages"].items():
        ds_ = [it["stages"][name] for it in items]
        si = StageInputs(instruction=list(instr))
        for s in d0["stream_idx"]:
            si.stream_missing[s] = torch.as_tensor(np.stack([d["stream_missing"][s] for d in ds_]))
            if "streams" in d0:
                si.streams[s] = torch.from_numpy(np.stack([d["streams"][s] for d in ds_]))
        for u in d0["upstream_tick"]:
            si.upstream_missing[u] = torch.as_tensor([d["upstream_missing"][u] for d in ds_])
        inputs[name] = si
        tick[name] = _long([d["tick"] for d in ds_])
        missing[name] = torch.as_tensor([d["missing"] for d in ds_])
        stale[name] = {s: _long([d["staleness_ns"][s] for d in ds_]) for s in d0["stream_idx"]}
        age[name] = {s: _long([d["age_ns"][s] for d in ds_]) for s in d0["stream_idx"]}
    action = None
    if "action" in items[0]:
        action = torch.from_numpy(np.stack([it["action"] for it in items]).astype(np.float32))
    return MultiRateBatch(
        inputs=inputs, stage_tick=tick, stage_missing=missing, staleness_ns=stale, age_ns=age,
        action=action, action_missing=torch.as_tensor([it["action_missing"] for it in items]),
        episode=_long([it["episode"] for it in items]), tick=_long([it["tick"] for it in items]),
        t_ns=_long([it["t_ns"] for it in items]), instruction=instr,
    )
