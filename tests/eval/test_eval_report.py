"""mrest report over eval.json files written by the eval code."""

from __future__ import annotations

import json

import pytest
from reach_env import SUITE, NamedPolicyFactory

from mrest.cli import main
from mrest.eval.evaluate import evaluate
from mrest.eval.protocol import TrainingEvalConfig, TrainingEvalProtocol
from mrest.eval.report import make_report

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    got = {}
    for method, seed, leftward in (("convnet", 0, 0.0), ("convnet", 1, 0.0),
                                   ("leftward", 0, 1.0)):
        for split in ("train", "heldout-visual"):
            out = root / f"{method}-s{seed}" / f"eval-{split}"
            res = evaluate(NamedPolicyFactory(method, seed, leftward), SUITE, split, 2,
                           seed=0, out_dir=out, progress=False)
            got[(method, seed, split)] = res.success_mean
    # a training-protocol evaluation lives in a run dir too; reports must skip it
    TrainingEvalProtocol(SUITE, TrainingEvalConfig(episodes_per_task=1),
                         out_dir=root / "convnet-s0" / "protocol").maybe_evaluate(
        4, NamedPolicyFactory("convnet", 0)())
    return root, got


def test_report_tables_cells_and_plots(runs, tmp_path):
    root, got = runs
    summary = make_report([root / "convnet-s0", root / "convnet-s1", root / "leftward-s0"],
                          tmp_path)
    cells = {(c["method"], c["split"]): c for c in summary["cells"]}
    assert set(cells) == {(m, sp) for m in ("convnet", "leftward")
                          for sp in ("train", "heldout-visual")}
    c = cells[("convnet", "train")]
    assert c["n_seeds"] == 2 and c["seeds"] == [0, 1]
    assert c["mean"] == pytest.approx((got[("convnet", 0, "train")]
                                       + got[("convnet", 1, "train")]) / 2)
    assert c["min"] <= c["mean"] <= c["max"]
    assert cells[("leftward", "train")]["n_seeds"] == 1
    assert len(summary["files"]) == 6  # the protocol eval.json is not among them
    md = (tmp_path / "report.md").read_text()
    assert "| method | reach-test: train | reach-test: heldout-visual |" in md
    assert "(n=2)" in md and "| leftward |" in md
    for name in ("success.png", "timeline.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG


def test_report_cli(runs, tmp_path, capsys):
    root, _ = runs
    assert main(["report", str(root), "--out", str(tmp_path)]) == 0
    assert "mrest report" in capsys.readouterr().out
    assert json.loads((tmp_path / "report.json").read_text())["plots"]
