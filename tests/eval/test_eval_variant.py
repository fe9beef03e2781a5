"""``mrest variant``: train + evaluate a named variant and append rows to a results table."""

from __future__ import annotations

import json

import reach_env  # noqa: F401  (registers the "synthetic" test suite)

from mrest.cli import main

TINY = ["policy.image_size=32", "policy.wrist_image_size=32", "policy.wrist_widths=8,16",
        "policy.wrist_blocks=1,1", "policy.wrist_stem_pool=false", "policy.width=32",
        "policy.heads=4", "policy.ff_dim=64", "policy.head_hidden=32",
        "policy.target_token=false", "policy.goal_token=false",
        "train.keypoint_loss_weight=0", "train.epochs=1", "train.steps_per_epoch=2",
        "train.batch_size=8"]


def _variant(tiny_trained_run, tmp_path, table, *extra):
    _, data, clip = tiny_trained_run
    sets = [a for o in TINY + ["vlm.backend=hf-clip", f"vlm.path={clip}"] for a in ("--set", o)]
    return main(["variant", "--name", "tiny", "--data", str(data), "--suite", "synthetic",
                 "--out", str(tmp_path / "variants"), "--episodes-per-task", "2",
                 "--workers", "1", "--table", str(table), *sets, *extra])


def test_variant_trains_evaluates_and_appends_rows(tiny_trained_run, tmp_path):
    table = tmp_path / "results.md"
    table.write_text("# Results\n\nSome text that must survive.\n")
    assert _variant(tiny_trained_run, tmp_path, table, "--splits", "train",
                    "heldout-visual", "--seeds", "test") == 0
    text = table.read_text()
    assert text.startswith("# Results\n\nSome text that must survive.")
    rows = [r for r in text.splitlines() if r.startswith("| tiny |")]
    assert [r.split(" | ")[4] for r in rows] == ["train", "heldout-visual"]
    assert all(" | test | 6 | " in r and "[" in r and "/6)" in r for r in rows)  # 3 tasks x 2
    ev = json.loads((tmp_path / "variants" / "tiny-s0" / "eval" / "train-test" /
                     "eval.json").read_text())
    assert ev["seed_set"] == "test" and len(ev["episodes"]) == 6
    assert f"({ev['successes']}/6)" in rows[0]
    # a second run resumes the finished training and adds rows below the first ones
    assert _variant(tiny_trained_run, tmp_path, table, "--splits", "train") == 0
    rows2 = [r for r in table.read_text().splitlines() if r.startswith("| tiny |")]
    assert rows2[:2] == rows and len(rows2) == 3


def test_variant_refuses_an_unknown_split_before_training(tiny_trained_run, tmp_path, capsys):
    table = tmp_path / "results.md"
    assert _variant(tiny_trained_run, tmp_path, table, "--splits", "nosuch") == 2
    assert "--splits ['nosuch']" in capsys.readouterr().err
    assert not (tmp_path / "variants").exists() and not table.exists()
