"""MT-Dynamic through the shared tools: `mrest collect --suite dynamic`, the store, replay."""

from __future__ import annotations

import numpy as np

from mrest.cli import main as mrest_main
from mrest.data.store import Dataset


def test_collect_inspect_and_replay_a_dynamic_episode(tmp_path, capsys):
    out = tmp_path / "dyn"
    assert mrest_main(["collect", "--suite", "dynamic", "--episodes", "1", "--out", str(out),
                       "--no-progress"]) == 0
    ds = Dataset.open(out)
    assert len(ds) == 1 and ds.suite["name"] == "dynamic"
    assert {"third_person_rgb", "turret_rgb", "force_torque", "proprio", "action"} <= set(
        ds.streams)
    ft_t = ds.times(0, "force_torque")
    assert ft_t[0] == 0 and np.all(np.diff(ft_t) == 4_000_000)  # 250 Hz, never resampled
    assert "block" in ds.episodes[0].instruction
    assert mrest_main(["data", "inspect", str(out)]) == 0
    assert "turret_rgb" in capsys.readouterr().out
    video = tmp_path / "ep0.mp4"
    assert mrest_main(["replay", str(out), "--out", str(video)]) == 0
    assert video.stat().st_size > 1000
