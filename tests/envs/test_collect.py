"""``mrest collect`` / ``mrest replay``: multi-rate recording, worker determinism, append."""

from __future__ import annotations

import numpy as np
import pytest

import mrest.envs  # noqa: F401
from mrest.cli import main
from mrest.data.store import Dataset
from mrest.envs.collect import CollectConfig, collect

FAST = {"episode_s": 4.0}


def _streams_equal(a: Dataset, b: Dataset, i: int, j: int) -> None:
    for s in a.streams:
        np.testing.assert_array_equal(a.times(i, s), b.times(j, s), err_msg=s)
        np.testing.assert_array_equal(a.read(i, s), b.read(j, s), err_msg=s)


@pytest.mark.slow
def test_workers_write_the_same_episodes_as_one_worker(tmp_path):
    one = collect(CollectConfig(episodes=2, out=str(tmp_path / "one"), env_kwargs=FAST),
                  progress=False)
    two = collect(CollectConfig(episodes=2, out=str(tmp_path / "two"), workers=2,
                                env_kwargs=FAST), progress=False)
    assert one["written"] == two["written"] == 2
    a, b = Dataset.open(tmp_path / "one"), Dataset.open(tmp_path / "two")
    for i in range(2):
        assert a.episodes[i].meta["seed"] == b.episodes[i].meta["seed"]
        assert a.episodes[i].instruction == b.episodes[i].instruction
        _streams_equal(a, b, i, i)


def test_collect_records_native_rates_and_appends_new_episodes(tmp_path):
    out = tmp_path / "d"
    s1 = collect(CollectConfig(episodes=1, out=str(out), seed=4, env_kwargs=FAST),
                 progress=False)
    assert s1["written"] == 1
    s2 = collect(CollectConfig(episodes=1, out=str(out), seed=4, env_kwargs=FAST),
                 progress=False)
    ds = Dataset.open(out)
    assert len(ds) == 2
    assert s2["first_attempt"] == s1["attempts"]  # appending continues, never repeats
    assert ds.episodes[0].meta["seed"] != ds.episodes[1].meta["seed"]
    for ep in ds.episodes:
        assert ep.meta["success"] is True and ep.split == "train"
        dur = ep.t_end_ns / 1e9
        for name, rate in (("third_person_rgb", 30), ("force_torque", 250), ("action", 75)):
            t = ds.times(ep.index, name)
            assert t[0] == 0 and np.all(np.diff(t) > 0)
            assert abs(len(t) - dur * rate) <= 2, (name, len(t), dur * rate)
    assert ds.suite["name"] == "coarse" and ds.suite["default_stages"]

    video = tmp_path / "ep.mp4"
    assert main(["replay", str(out), "--episode", "1", "--out", str(video)]) == 0
    import imageio.v2 as imageio

    frames = [f for f in imageio.get_reader(str(video), format="FFMPEG")]  # noqa: C416
    assert len(frames) == len(ds.times(1, "third_person_rgb"))
    assert frames[0].shape[0] > 96 and frames[0].std() > 5


def test_cli_rejects_bad_input_cleanly(tmp_path, capsys):
    assert main(["collect", "--episodes", "1", "--out", str(tmp_path / "x"),
                 "--split", "nowhere"]) == 2
    assert "unknown split" in capsys.readouterr().err
    assert main(["collect", "--suite", "nope", "--episodes", "1", "--out",
                 str(tmp_path / "x")]) == 2
    assert main(["replay", str(tmp_path / "missing"), "--out", str(tmp_path / "v.mp4")]) == 2


def test_action_noise_perturbs_execution_but_records_the_clean_expert_action(tmp_path):
    """DART: same seed, noisy execution -> different trajectory; labels are expert actions."""
    clean = collect(CollectConfig(episodes=1, out=str(tmp_path / "clean"), env_kwargs=FAST),
                    progress=False)
    noisy = collect(CollectConfig(episodes=1, out=str(tmp_path / "noisy"), env_kwargs=FAST,
                                  action_noise=0.3), progress=False)
    assert clean["written"] == noisy["written"] == 1
    a, b = Dataset.open(tmp_path / "clean"), Dataset.open(tmp_path / "noisy")
    assert a.episodes[0].meta["seed"] == b.episodes[0].meta["seed"]
    assert b.episodes[0].meta["action_noise"] == 0.3
    pa, pb = a.read(0, "proprio"), b.read(0, "proprio")
    n = min(len(pa), len(pb))
    assert not np.allclose(pa[:n, :3], pb[:n, :3], atol=1e-4)  # the executed path differs
    act = b.read(0, "action")
    assert np.all(np.abs(act[:, :3]) <= 0.01 + 1e-7)  # labels within the expert's bounds
    with pytest.raises(ValueError, match="action_noise"):
        collect(CollectConfig(episodes=1, out=str(tmp_path / "bad"), action_noise=-1.0),
                progress=False)


def test_bursts_push_the_hand_off_its_path_and_record_the_expert_action(tmp_path):
    """A burst moves the executed target ~distance off the clean path; labels stay clean."""
    from mrest.envs.collect import BurstConfig

    clean = collect(CollectConfig(episodes=1, out=str(tmp_path / "clean"), env_kwargs=FAST),
                    progress=False)
    burst = collect(CollectConfig(episodes=1, out=str(tmp_path / "burst"), env_kwargs=FAST,
                                  bursts=BurstConfig(rate_hz=4.0, distance_m=0.02)),
                    progress=False)
    assert clean["written"] == burst["written"] == 1
    a, b = Dataset.open(tmp_path / "clean"), Dataset.open(tmp_path / "burst")
    assert b.episodes[0].meta["bursts"] >= 1 and a.episodes[0].meta["bursts"] == 0
    pa, pb = a.read(0, "proprio"), b.read(0, "proprio")
    n = min(len(pa), len(pb))
    gap = np.linalg.norm(pa[:n, :3] - pb[:n, :3], axis=1)
    assert gap.max() > 0.008  # centimetre-scale excursions, unlike per-tick noise
    act = b.read(0, "action")
    assert np.all(np.abs(act[:, :3]) <= 0.01 + 1e-7)


def test_bursts_only_when_perturbable_and_keep_the_gripper_command() -> None:
    from types import SimpleNamespace

    from mrest.envs.collect import BurstConfig, _Bursts

    b = _Bursts(SimpleNamespace(control_hz=75.0), seed=1,
                cfg=BurstConfig(rate_hz=75.0, distance_m=0.03, duration_s=0.2))
    a = np.array([0.001, 0.0, 0.0, 1.0], np.float32)
    assert np.array_equal(b.apply(a, perturbable=False), a) and b.count == 0
    out = [b.apply(a, perturbable=True) for _ in range(15)]  # one burst of 15 ticks
    assert b.count == 1 and all(o[3] == 1.0 for o in out)
    travel = np.sum([o[:3] for o in out], axis=0)
    assert np.linalg.norm(travel) == pytest.approx(0.03, rel=1e-5)
    with pytest.raises(ValueError, match="burst"):
        _Bursts(SimpleNamespace(control_hz=75.0), 0, BurstConfig(rate_hz=-1.0))
