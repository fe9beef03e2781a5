"""Feature cache: equals recomputation, keyed by data + backbone + resolution, rebuilt on change."""

from __future__ import annotations

from dataclasses import replace

import torch

from mrest.data.store import Dataset
from mrest.data.synthetic import write_synthetic_dataset
from mrest.models.tiny import tiny_config
from mrest.models.vlm.tiny_clip import save_tiny_clip
from mrest.train.feature_cache import FeatureCache
from mrest.train.loop import setup


def _open(cfg, data, cache_dir):
    ds, policy, _, tdata = setup(cfg, data)
    frames = tdata.third_person_frames(policy.tp_stream)
    return FeatureCache.open(cache_dir, ds, policy, frames), policy, tdata


def test_cached_features_equal_recomputed(tmp_path, clip_dir, dataset):
    cache, policy, tdata = _open(tiny_config(clip_dir), dataset, tmp_path / "c")
    policy.eval()
    idx = tdata.epoch_batches(0, 8, grouped=True, seed=0)[0]
    choice = torch.arange(len(idx)) % cache.num_offsets
    b_cached = tdata.make_batch(idx, cache, offset_choice=choice)
    b_raw = tdata.make_batch(idx, None)
    slow = b_raw.inputs[policy.vlm_stage]
    ns = slow.streams[policy.tp_stream].shape[0]
    offs = torch.tensor(policy.tp_offsets)[choice[:ns]]
    direct = policy.vlm_features(slow.streams[policy.tp_stream][:, -1], offs)
    assert b_cached.vlm_features.shape == direct.shape
    torch.testing.assert_close(b_cached.vlm_features, direct, atol=2e-2, rtol=1e-2)
    # centre offset (index 0) is the eval view
    assert policy.tp_offsets[0] == policy.tp_geom.center


def test_rebuilt_only_when_a_key_changes(tmp_path, clip_dir):
    data = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.6)
    cfg = tiny_config(clip_dir)
    cdir = tmp_path / "cache"
    c1, _, _ = _open(cfg, data, cdir)
    assert sorted(c1.built) == [0, 1]
    c2, _, _ = _open(cfg, data, cdir)
    assert c2.built == [] and c2.directory == c1.directory          # same key: reused
    # dataset content changes (an episode appended): only the new episode is computed
    write_synthetic_dataset(data, episodes=1, seconds=0.6, seed=3)
    assert len(Dataset.open(data)) == 3
    c3, _, _ = _open(cfg, data, cdir)
    assert c3.built == [2]
    # another backbone (different weights): a new key, everything rebuilt
    other = save_tiny_clip(tmp_path / "clip2", seed=7)
    c4, _, _ = _open(replace(cfg, vlm=replace(cfg.vlm, path=str(other))), data, cdir)
    assert c4.directory != c1.directory and sorted(c4.built) == [0, 1, 2]
    # another resolution: a new key
    cfg5 = replace(cfg, policy=replace(cfg.policy, image_size=24))
    c5, _, _ = _open(cfg5, data, cdir)
    assert c5.directory not in (c1.directory, c4.directory) and len(c5.built) == 3
    assert c5.feature_shape == c1.feature_shape  # CLIP resizes to its own input inside


def test_features_do_not_depend_on_how_many_images_a_backbone_call_takes(clip_dir, dataset):
    from mrest.train.feature_cache import compute_features

    ds, policy, _, tdata = setup(tiny_config(clip_dir), dataset)
    policy.eval()
    ep, frames = next(iter(tdata.third_person_frames(policy.tp_stream).items()))
    k = len(policy.tp_offsets)
    one_frame_a_call = compute_features(ds, ep, policy.tp_stream, frames, policy, batch_size=k)
    all_in_one = compute_features(ds, ep, policy.tp_stream, frames, policy,
                                  batch_size=k * len(frames))
    assert one_frame_a_call.shape[:2] == (len(frames), k)
    torch.testing.assert_close(one_frame_a_call.float(), all_in_one.float(), atol=2e-3,
                               rtol=1e-3)
    # offset j of frame i is the backbone's view of that crop
    offs = torch.tensor(policy.tp_offsets)
    imgs = torch.from_numpy(ds.read(ep, policy.tp_stream, frames[:1])).expand(k, -1, -1, -1)
    direct = policy.vlm_features(imgs, offs)
    torch.testing.assert_close(all_in_one[0].float(), direct, atol=2e-2, rtol=1e-2)
