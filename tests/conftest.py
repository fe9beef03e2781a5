"""Fixtures shared across test directories."""

import pytest


@pytest.fixture(scope="session")
def tiny_trained_run(tmp_path_factory):
    """(checkpoint dir, dataset dir, tiny CLIP dir): a real checkpoint written by
    ``mrest.train`` on a tiny synthetic dataset (suite "synthetic"), trained once per session
    for the evaluation and runtime tests alike."""
    from mrest.data.synthetic import write_synthetic_dataset
    from mrest.models.tiny import tiny_config
    from mrest.models.vlm.tiny_clip import save_tiny_clip
    from mrest.train.loop import train

    root = tmp_path_factory.mktemp("tiny_run")
    clip = save_tiny_clip(root / "clip", image_size=32, patch_size=8)
    data = write_synthetic_dataset(root / "data", episodes=3, seconds=1.0, image_hw=(32, 32))
    cfg = tiny_config(clip)
    cfg.train.epochs, cfg.train.steps_per_epoch = 1, 2
    return train(cfg, data, root / "run", quiet=True).checkpoint, data, clip


@pytest.fixture(scope="session")
def tiny_chunked_run(tiny_trained_run, tmp_path_factory):
    """(checkpoint dir, dataset dir, tiny CLIP dir) of a tiny policy whose fast stage
    predicts chunks of 4 actions (``policy.action_chunk=4``), on the same synthetic data."""
    from mrest.models.tiny import tiny_config
    from mrest.train.loop import train

    _, data, clip = tiny_trained_run
    cfg = tiny_config(clip)
    cfg.train.epochs, cfg.train.steps_per_epoch = 1, 2
    cfg.policy.action_chunk = 4
    root = tmp_path_factory.mktemp("tiny_chunked")
    return train(cfg, data, root / "run", quiet=True).checkpoint, data, clip


@pytest.fixture(scope="session")
def coarse_data(tmp_path_factory):
    """Three MT-Coarse expert episodes (the real collection path), collected once per session
    for every test that trains or evaluates on the suite itself."""
    from mrest.envs.collect import CollectConfig, collect

    data = tmp_path_factory.mktemp("coarse") / "data"
    collect(CollectConfig(suite="coarse", episodes=3, out=str(data)), progress=False)
    return data
