"""Static keypoint scenes: fresh scenes of the data's suite, labelled from their metadata."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mrest.data.store import Dataset


@pytest.fixture(scope="module")
def coarse_two(tmp_path_factory):
    from mrest.envs.collect import CollectConfig, collect

    data = tmp_path_factory.mktemp("coarse2") / "data"
    collect(CollectConfig(suite="coarse", episodes=2, out=str(data)), progress=False)
    return data


def test_scenes_match_the_recording_and_are_labelled_like_demonstrations(coarse_two):
    from mrest.envs.suites.coarse import CoarseEnv
    from mrest.train.keypoint_scenes import SCENE_SEED_BASE, render_scenes

    ds = Dataset.open(coarse_two)
    images, texts, xy, valid = render_scenes(ds, 4, "third_person_rgb")
    assert images.shape == (4, *ds.streams["third_person_rgb"].shape)
    assert len(set(texts)) > 1 and valid[:, 0].all()
    # the label is where the named object stands in that very scene
    env = CoarseEnv(split="train")
    env.reset(seed=SCENE_SEED_BASE + 2, options={"split": "train"})
    np.testing.assert_allclose(xy[2, 0], env.privileged_state()["object_pos"][:2], atol=1e-5)
    assert env.instruction == texts[2]
    env.close()
    # scenes differ from the demonstrations (other seeds)
    first = np.asarray(ds.read(0, "third_person_rgb", [0])[0])
    assert not any(np.array_equal(first, im) for im in images)


def test_training_adds_the_scene_keypoint_loss(coarse_two, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from mrest.configs import apply_overrides, preset
    from mrest.train.loop import train

    cfg = apply_overrides(preset("cpu"), [
        "vlm.backend=mini", "train.epochs=1", "train.steps_per_epoch=2", "train.batch_size=16",
        "train.keypoint_scenes=6", "train.keypoint_scene_batch=4", "train.log_every_steps=1",
        "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1"])
    torch.manual_seed(0)
    res = train(cfg, coarse_two, tmp_path / "run", quiet=True, progress=False)
    acc = EventAccumulator(str(tmp_path / "run" / "tb"))
    acc.Reload()
    values = [e.value for e in acc.Scalars("train/loss_keypoint_scenes")]
    assert len(values) == 2 and all(np.isfinite(values)) and values[0] > 0
    assert res.steps == 2


def test_a_finetuned_vlm_encodes_the_scenes_live_and_bypasses_the_feature_cache(coarse_two,
                                                                                 tmp_path):
    """Cached features of a VLM that trains would go stale: with ``vlm.finetune`` the scenes
    keep their images, the backbone gets the scene loss's gradient, and no cache is built."""
    from mrest.configs import apply_overrides, preset
    from mrest.train.keypoint_scenes import build_keypoint_scenes
    from mrest.train.loop import setup, train

    sets = ["vlm.backend=mini", "vlm.finetune=true", "train.epochs=1",
            "train.steps_per_epoch=1", "train.batch_size=8", "train.keypoint_scenes=4",
            "train.keypoint_scene_batch=4", "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1"]
    cfg = apply_overrides(preset("cpu"), sets)
    ds, policy, _, _ = setup(cfg, coarse_two)
    scenes = build_keypoint_scenes(policy, ds, 4)
    assert scenes.features is None and scenes.images.shape[0] == 4
    sc = scenes.batch(4, torch.Generator().manual_seed(0))
    policy.train()
    tokens = policy.slow_forward(sc.slow_inputs(), sc.features)
    loss = policy.keypoint_head.loss(tokens[:, -policy.n_keypoints:], sc.xy, sc.valid)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0
               for p in policy.backbone.parameters())
    res = train(cfg, coarse_two, tmp_path / "run", quiet=True, progress=False)
    assert res.steps == 1 and not (tmp_path / "run" / "feature_cache").exists()


def test_frozen_scenes_carry_their_grounding_prior_and_the_loss_is_the_same_with_it(coarse_two):
    """The prior of a frozen VLM never changes, so the scenes compute it once; the slow
    stage's keypoint tokens come out as if it had been computed in the step."""
    from mrest.configs import apply_overrides, preset
    from mrest.train.keypoint_scenes import build_keypoint_scenes
    from mrest.train.loop import setup

    cfg = apply_overrides(preset("cpu"), ["vlm.backend=mini", "policy.wrist_widths=8,16",
                                          "policy.wrist_blocks=1,1"])
    _, policy, _, _ = setup(cfg, coarse_two)
    assert policy.grounding_prior
    scenes = build_keypoint_scenes(policy, Dataset.open(coarse_two), 5, batch=2)
    assert scenes.prior is not None and scenes.prior.shape == scenes.features.shape[:1] + (
        scenes.features.shape[2],)
    sc = scenes.batch(4, torch.Generator().manual_seed(0))
    policy.eval()
    with torch.no_grad():
        given = policy.slow_forward(sc.slow_inputs(), sc.features, sc.prior)
        live = policy.slow_forward(sc.slow_inputs(), sc.features)
    torch.testing.assert_close(given, live, atol=1e-5, rtol=1e-5)
