"""Training batches from the multi-rate store: sampler picks -> rate-aware :class:`TrainBatch`.

The sampler (``mrest.data.sampler``) resolves every control tick through the stage chain by the
schedule rule; here its picks are deduplicated so each distinct slow tick and each distinct mid
tick of a batch becomes one row, computed once. Vector streams are held in RAM (small); images
are read through the store's chunk cache; third-person features may come from the cache.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mrest.data.sampler import MultiRateSampler, rate_grouped_batches
from mrest.data.store import Dataset
from mrest.models.factory import vlm_camera
from mrest.models.policy import StageRoles, TrainBatch, stage_roles
from mrest.policy_api import StageInputs
from mrest.streams import StageSpec, StreamKind, TargetLead
from mrest.train.keypoint_labels import EpisodeKeypoints, episode_keypoints
from mrest.train.ram_streams import RamStream

if TYPE_CHECKING:
    from mrest.train.feature_cache import FeatureCache


WRIST_OFFSET_RANGE_M = 0.15
"""Wrist offset labels farther than this (m, per axis) are dropped: the object is out of view."""


class TrainData:
    """Control ticks of the selected episodes, batched naively or rate-aware."""

    def __init__(self, ds: Dataset, stages: Sequence[StageSpec],
                 split: str | Sequence[str] | None = "train",
                 episodes: Sequence[int] | None = None, action_chunk: int = 1,
                 target_lead: TargetLead | None = None, roles: StageRoles | None = None):
        """``action_chunk`` H > 1 labels each control tick with its next H actions.
        ``target_lead`` relabels the target-moving action dims as target-relative-to-hand
        (:func:`target_relative_actions`). ``roles``: which stage reads which camera (default:
        from the stages and the dataset's suite record, as the policy assigns them)."""
        if action_chunk < 1:
            raise ValueError(f"action_chunk must be >= 1, got {action_chunk}")
        self.action_chunk = int(action_chunk)
        self.ds = ds
        self.stages = tuple(stages)
        self.roles = roles or stage_roles(self.stages, ds.streams,
                                          vlm_camera(ds.suite, ds.streams))
        # every episode's times and vector samples in one store read per array, not one per
        # episode and stream (30 s of zarr overhead for 600 episodes)
        ds.prefetch(list(ds.streams), ds.episodes_in_split(split),
                    data=[n for n, sp in ds.streams.items() if sp.kind != StreamKind.RGB])
        self.sampler = MultiRateSampler(ds, self.stages, split=split, load=False)
        self.action_stream = self.sampler.action_stream
        if self.action_stream is None:
            raise ValueError("the dataset has no action stream to clone")
        keep_eps = set(self.sampler.episodes if episodes is None else episodes)
        self.episodes = [e for e in self.sampler.episodes if e in keep_eps]
        if not self.episodes:
            raise ValueError(f"no episodes to train on (split {split!r})")
        self.vector_streams = sorted({s for st in self.stages for s in st.streams
                                      if ds.streams[s].kind != StreamKind.RGB}
                                     | {self.action_stream})
        # small vector streams live in RAM: (N, *shape) per (episode, stream)
        self._vectors = {(e, s): np.asarray(ds.read(e, s)) for e in self.episodes
                         for s in self.vector_streams}
        if target_lead is not None:
            for e in self.episodes:
                self._vectors[(e, self.action_stream)] = target_relative_actions(
                    self._vectors[(e, self.action_stream)],
                    np.asarray(ds.times(e, self.action_stream), np.int64),
                    np.asarray(ds.read(e, target_lead.stream)),
                    np.asarray(ds.times(e, target_lead.stream), np.int64), target_lead)
        self.groups = self._labelled_groups()
        self.keypoints: dict[int, EpisodeKeypoints] = {
            e: episode_keypoints(ds.episodes[e].meta) for e in self.episodes}
        self._times: dict[tuple[int, str], np.ndarray] = {}
        # streams held in RAM as one array each (vector streams, and images after
        # preload_images), read for a whole batch in one indexing step
        self._ram: dict[str, RamStream] = {}

    def preload_images(self, streams: Sequence[str], max_bytes: int) -> bool:
        """Hold ``streams`` of the selected episodes in RAM, as stored, if they fit ``max_bytes``.

        Batches then index them instead of going through the store's chunk cache (an LRU that
        thrashes once random batches span more chunks than it holds). Returns whether they fit.
        (Loading concatenates the episodes: twice that memory for a moment.)
        """
        sample = {s: int(np.prod(self.ds.streams[s].shape)) * np.dtype(self.ds.streams[s].dtype)
                  .itemsize for s in streams}
        need = sum(self.ds.episodes[e].length[s] * sample[s] for e in self.episodes
                   for s in streams)
        if need > max_bytes:
            return False
        for s in streams:
            self._ram[s] = RamStream(self.episodes, self.ds.read_episodes(s, self.episodes))
        return True

    # ---------------------------------------------------------------- indexing
    def _labelled_groups(self) -> list[np.ndarray]:
        """Groups of item indices sharing a mid tick, without ticks that have no action yet."""
        out = []
        keep = set(self.episodes)
        for g in self.sampler.groups():
            ep, _ = self.sampler.locate(int(g[0]))
            if ep not in keep:
                continue
            ok = [int(i) for i in g if self._has_action(int(i))]
            if ok:
                out.append(np.asarray(ok, dtype=np.int64))
        return out

    def _has_action(self, index: int) -> bool:
        return self.sampler.action_index(index) >= 0

    @property
    def num_items(self) -> int:
        return int(sum(len(g) for g in self.groups))

    def epoch_batches(self, epoch: int, batch_size: int, grouped: bool, seed: int,
                      steps: int | None = None) -> list[list[int]]:
        """Index batches of one epoch (deterministic in ``seed`` and ``epoch``)."""
        out: list[list[int]] = []
        rep = 0
        while True:
            s = seed * 1_000_003 + epoch * 1_009 + rep
            if grouped:
                b = rate_grouped_batches(self.groups, batch_size, shuffle=True, seed=s)
            else:
                items = np.concatenate(self.groups)
                np.random.default_rng(s).shuffle(items)
                b = [items[i:i + batch_size].tolist() for i in range(0, len(items), batch_size)]
            out.extend(b)
            rep += 1
            if steps is None:
                return out
            if len(out) >= steps:
                return out[:steps]

    def label_count(self, indices: Sequence[int]) -> int:
        """Action labels the behaviour-cloning loss of these items averages over: the entries
        of each item's chunk that lie inside its episode (``action_valid`` of their batch)."""
        total = 0
        for i in indices:
            ep, _ = self.sampler.locate(int(i))
            n = len(self._vectors[(ep, self.action_stream)])
            total += min(self.action_chunk, n - self.sampler.action_index(int(i)))
        return total

    # ---------------------------------------------------------------- statistics
    def vector_samples(self) -> dict[str, np.ndarray]:
        """stream -> all samples of the training episodes, (N, d) float64 (normaliser fit)."""
        return {s: np.concatenate([self._vectors[(e, s)].reshape(
            self._vectors[(e, s)].shape[0], -1) for e in self.episodes]).astype(np.float64)
            for s in self.vector_streams}

    def third_person_frames(self, stream: str) -> dict[int, np.ndarray]:
        """episode -> sorted distinct frame indices of ``stream`` the VLM stage ever reads."""
        slow = self.roles.vlm_stage
        out: dict[int, np.ndarray] = {}
        if slow is None:
            return out
        for e in self.episodes:
            idx = self.sampler.resolved(e)[slow].stream_idx[stream]
            out[e] = np.unique(idx[idx >= 0])
        return out

    # ---------------------------------------------------------------- batches
    def make_batch(self, indices: Sequence[int], cache: FeatureCache | None = None,
                   offset_choice: torch.Tensor | None = None, dedupe: bool = True
                   ) -> TrainBatch:
        """Rate-aware batch for the given items.

        ``dedupe=False`` gives every control tick its own row in every stage (the naive loop
        that recomputes the whole chain per sample, for benchmarks).

        With ``cache``, third-person images are not read: features of a random fixed crop
        offset (``offset_choice`` per slow row, else drawn from torch's RNG) are looked up.
        """
        items = self.sampler.__getitems__(list(indices))
        names = [s.name for s in self.stages]
        # the last stage has a row per item; each upstream stage one per distinct tick of it
        stage_items: dict[str, list[dict[str, Any]]] = {names[-1]: items}
        rows: dict[str, torch.Tensor] = {}
        for cur, up in zip(names[:0:-1], names[-2::-1], strict=True):
            its = stage_items[cur]
            first, of = _dedupe(its, up) if dedupe else (list(range(len(its))),
                                                         list(range(len(its))))
            stage_items[up] = [its[j] for j in first]
            rows[cur] = torch.as_tensor(of, dtype=torch.long)
        vs, tp = self.roles.vlm_stage, self.roles.vlm_stream
        inputs: dict[str, StageInputs] = {}
        features = None
        for n in names:
            if n != vs or cache is None or tp is None:
                inputs[n] = self._stage_inputs(stage_items[n], n)
                continue
            inputs[n] = self._stage_inputs(stage_items[n], n, skip=(tp,))
            frames = [(it["episode"], int(it["stages"][n]["stream_idx"][tp][-1]))
                      for it in stage_items[n]]
            if offset_choice is None:
                offset_choice = torch.randint(0, cache.num_offsets, (len(frames),))
            features = cache.lookup(frames, offset_choice)
            inputs[n].stream_missing[tp] = torch.tensor([[f < 0] for _, f in frames])
        kp_xy = kp_valid = off = off_valid = None
        if vs is not None and tp is not None:
            kp_xy, kp_valid = self._keypoint_labels(stage_items[vs], tp)
        if self.roles.wrist_stage is not None:
            off, off_valid = self._wrist_offset_labels(stage_items[self.roles.wrist_stage])
        action, action_valid = self._action_labels(items)
        return TrainBatch(inputs=inputs, rows=rows, action=action, action_valid=action_valid,
                          vlm_features=features, keypoints=kp_xy, keypoint_valid=kp_valid,
                          wrist_offset=off, wrist_offset_valid=off_valid)

    def _action_labels(self, items: list[dict[str, Any]]
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(Bf, A) labels, or with chunking (Bf, H, A) labels of the next H actions and
        (Bf, H) validity (entries past the episode's end repeat its last action, unused)."""
        h = self.action_chunk
        rows, valid = [], []
        for it in items:
            acts = self._vectors[(it["episode"], self.action_stream)]
            idx = it["action_idx"] + np.arange(h)
            valid.append(idx < len(acts))
            rows.append(acts[np.minimum(idx, len(acts) - 1)])
        action = torch.from_numpy(np.stack(rows).astype(np.float32))           # (Bf, H, A)
        if h == 1:
            return action[:, 0], None
        return action, torch.from_numpy(np.stack(valid))

    def keypoint_table(self, tp_stream: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Labels of every slow-stage image of the training episodes: (M, K, 2), (M, K)."""
        xy, valid = [], []
        for e, frames in self.third_person_frames(tp_stream).items():
            kp = self.keypoints[e]
            xy.append(np.broadcast_to(kp.xy, (len(frames), *kp.xy.shape)))
            valid.append(kp.at(self._frame_times(e, tp_stream)[frames]))
        return (torch.from_numpy(np.concatenate(xy).astype(np.float32)),
                torch.from_numpy(np.concatenate(valid)))

    def _keypoint_labels(self, slow_items: list[dict[str, Any]], tp_stream: str
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """(Bs, K, 2) world labels and (Bs, K) validity of the slow rows' images."""
        xy, valid = [], []
        slow = self.roles.vlm_stage
        for it in slow_items:
            kp = self.keypoints[it["episode"]]
            f = int(it["stages"][slow]["stream_idx"][tp_stream][-1])
            xy.append(kp.xy)
            if f < 0:
                valid.append(np.zeros(len(kp.xy), bool))
            else:
                t = self._frame_times(it["episode"], tp_stream)[f]
                valid.append(kp.at(np.array([t]))[0])
        return torch.from_numpy(np.stack(xy)), torch.from_numpy(np.stack(valid))

    def _wrist_offset_labels(self, mid_items: list[dict[str, Any]]
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """(Bm, 2) named object minus TCP, world (x, y) metres, at each mid row's wrist image,
        and (Bm,) validity: the object had not moved, was near the hand, and the suite says
        which proprio dims are the TCP (``suite["tcp_xy"]``)."""
        out = np.zeros((len(mid_items), 2), np.float32)
        valid = np.zeros(len(mid_items), bool)
        tcp = self.ds.suite.get("tcp_xy")
        mid, rgb = self.roles.wrist_stage, self.roles.wrist_stream
        if not tcp or mid is None or rgb is None:
            return torch.from_numpy(out), torch.from_numpy(valid)
        stream, dims = tcp["stream"], list(tcp["index"])
        for r, it in enumerate(mid_items):
            e = it["episode"]
            f = int(it["stages"][mid]["stream_idx"][rgb][-1])
            if f < 0:
                continue
            t = self._frame_times(e, rgb)[f]
            j = int(np.searchsorted(self._frame_times(e, stream), t, side="right")) - 1
            kp = self.keypoints[e]
            if j < 0 or not kp.at(np.array([t]))[0, 0]:
                continue
            out[r] = kp.xy[0] - self._vector(e, stream)[j].reshape(-1)[dims]
            valid[r] = bool(np.abs(out[r]).max() < WRIST_OFFSET_RANGE_M)
        return torch.from_numpy(out), torch.from_numpy(valid)

    def _vector(self, episode: int, stream: str) -> np.ndarray:
        if (episode, stream) not in self._vectors:
            self._vectors[(episode, stream)] = np.asarray(self.ds.read(episode, stream))
        return self._vectors[(episode, stream)]

    def _frame_times(self, episode: int, stream: str) -> np.ndarray:
        key = (episode, stream)
        if key not in self._times:
            self._times[key] = np.asarray(self.ds.times(episode, stream), dtype=np.int64)
        return self._times[key]

    def _stage_inputs(self, items: list[dict[str, Any]], stage: str,
                      skip: tuple[str, ...] = ()) -> StageInputs:
        si = StageInputs(instruction=[it["instruction"] for it in items])
        d0 = items[0]["stages"][stage]
        for s in d0["stream_idx"]:
            idx = np.stack([it["stages"][stage]["stream_idx"][s] for it in items])  # (B, W)
            si.stream_missing[s] = torch.from_numpy(idx < 0)
            if s in skip:
                continue
            si.streams[s] = torch.from_numpy(self._read(items, s, idx))
        for u in d0["upstream_tick"]:
            si.upstream_missing[u] = torch.tensor(
                [it["stages"][stage]["upstream_missing"][u] for it in items])
        return si

    def _read(self, items: list[dict[str, Any]], stream: str, idx: np.ndarray) -> np.ndarray:
        """(B, W) sample indices (-1 = missing -> zeros) -> (B, W, *shape)."""
        spec = self.ds.streams[stream]
        eps = np.array([it["episode"] for it in items])
        ram = self._ram_stream(stream)
        if ram is not None:
            return ram.take(eps, idx)
        out = np.zeros((*idx.shape, *spec.shape), dtype=spec.dtype)
        for e in np.unique(eps):
            rows = np.flatnonzero(eps == e)
            sub = idx[rows]
            if (e, stream) in self._vectors:
                data = self._vectors[(int(e), stream)]
                vals = data[np.clip(sub, 0, None)]
                vals[sub < 0] = 0
                out[rows] = vals
            else:
                out[rows] = self.ds.read(int(e), stream, sub)
        return out

    def _ram_stream(self, stream: str) -> RamStream | None:
        """Every selected episode's samples of ``stream`` as one array, if held in RAM."""
        if stream not in self._ram and stream in self.vector_streams:
            self._ram[stream] = RamStream(self.episodes,
                                          [self._vectors[(e, stream)] for e in self.episodes])
        return self._ram.get(stream)


def target_relative_actions(action: np.ndarray, action_t: np.ndarray, proprio: np.ndarray,
                            proprio_t: np.ndarray, lead: TargetLead) -> np.ndarray:
    """(N, A) delta actions -> the same with the target-moving dims replaced by where the
    target ends up relative to the hand: the lead in the latest proprio sample captured at or
    before each action's tick (what the fast stage reads there; 0 before the first sample,
    when the target is the hand) plus the move, clipped to the suite's lead limit."""
    j = np.searchsorted(proprio_t, action_t, side="right") - 1                 # (N,)
    seen = proprio.reshape(len(proprio), -1)[:, list(lead.index)]              # (M, 3)
    observed = np.where((j >= 0)[:, None], seen[np.clip(j, 0, None)], 0.0)     # (N, 3)
    out = np.array(action, dtype=np.float32, copy=True)
    dims = list(lead.action_index)
    out[:, dims] = np.clip(observed + out[:, dims], -lead.max_lead_m, lead.max_lead_m)
    return out


def _dedupe(items: list[dict[str, Any]], stage: str) -> tuple[list[int], list[int]]:
    """Distinct (episode, tick of ``stage``) among items -> (first item of each, row of each)."""
    first: dict[tuple[int, int], int] = {}
    rows: list[int] = []
    order: list[int] = []
    for i, it in enumerate(items):
        key = (it["episode"], it["stages"][stage]["tick"])
        if key not in first:
            first[key] = len(order)
            order.append(i)
        rows.append(first[key])
    return order, rows
