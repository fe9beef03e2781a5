"""``mrest data inspect|validate`` on datasets written by the synthetic helper."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mrest.cli import main
from mrest.data import layout
from mrest.data.synthetic import write_synthetic_dataset


@pytest.mark.parametrize("drop_prob", [0.0, 0.15])
def test_inspect_json_reports_nominal_rates_within_1_percent(
        tmp_path: Path, capsys: pytest.CaptureFixture, drop_prob: float) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=3, seconds=2.0, image_hw=(8, 8),
                                   drop_prob=drop_prob, splits=("train", "heldout"))
    assert main(["data", "inspect", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["num_episodes"] == 3
    assert out["splits"] == {"train": 2, "heldout": 1}
    assert [e["instruction"] for e in out["episodes"]][0] == "pick up the red block"
    assert out["episodes"][0]["duration_s"] == pytest.approx(2.0)
    rates = {s["name"]: s for s in out["streams"]}
    assert set(rates) == {"third_person_rgb", "wrist_rgb", "force_torque", "proprio", "action"}
    for s in rates.values():
        assert abs(s["measured_rate_hz"] / s["nominal_rate_hz"] - 1) < 0.01, s
    if drop_prob:
        assert rates["wrist_rgb"]["dropped"] > 0


def test_inspect_table_lists_streams_and_episodes(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.5, image_hw=(8, 8))
    assert main(["data", "inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "force_torque" in out and "push the blue cube to the left" in out
    assert main(["data", "validate", str(path)]) == 0
    assert "ok: 2 episodes" in capsys.readouterr().out


def test_truncated_chunk_exits_nonzero_naming_the_stream(tmp_path: Path) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.5, image_hw=(8, 8))
    chunk = layout.chunk_file(layout.stream_dir(path, "third_person_rgb") / "data", 1, 4)
    chunk.write_bytes(chunk.read_bytes()[:40])
    for action in ("inspect", "validate"):
        proc = subprocess.run([str(Path(sys.executable).parent / "mrest"), "data", action,
                               str(path)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode != 0
        assert "episode 1, stream 'third_person_rgb'" in proc.stderr
        assert "Traceback" not in proc.stderr


def test_inspect_of_a_non_dataset_is_a_clean_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    assert main(["data", "inspect", str(tmp_path)]) == 2
    assert "not an mrest dataset" in capsys.readouterr().err
