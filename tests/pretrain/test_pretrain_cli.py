"""``mrest pretrain-vlm``: argument errors are clean, the tiny preset writes a loadable build."""

from __future__ import annotations

import json

import pytest

from mrest.cli import main


def test_unknown_preset_is_a_user_error(capsys):
    assert main(["pretrain-vlm", "--preset", "huge", "--out", "x"]) == 2
    assert "unknown preset 'huge'" in capsys.readouterr().err


def test_refuses_to_overwrite_a_non_empty_out(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert main(["pretrain-vlm", "--preset", "tiny", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "mine"


def test_negative_steps_is_a_user_error(capsys):
    assert main(["pretrain-vlm", "--preset", "tiny", "--steps", "0", "--out", "x"]) == 2
    assert "--steps must be positive" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_preset_writes_weights_config_and_report(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MREST_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "mini"
    assert main(["pretrain-vlm", "--preset", "tiny", "--steps", "2", "--out", str(out),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "retrieval top-1" in text and "chance" in text
    report = json.loads((out / "report.json").read_text())
    assert report["pretrain"]["steps"] == 2
    assert set(report["timings"]) >= {"render_s", "encode_text_s", "train_s", "total_s"}
    from mrest.models.vlm import build_backbone

    vlm = build_backbone("mini", path=out)
    assert vlm.identity()["config"]["tower"]["width"] == 32
