"""Cell records (mrest.experiments.archive): a finished cell's record is written to the
results directory, the report reads it once the cell's directory is gone, a record the file
now declares otherwise is left out as stale, a damaged record is refused by name, and the
records committed for experiments/paper.toml all match that file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiment_grid import RATE, REPO, tiny_grid
from mrest.cli import main


def with_results(f: Path, results: Path) -> Path:
    text = f.read_text().replace('name = "tiny"\n', f'name = "tiny"\nresults = "{results}"\n')
    f.write_text(text)
    return f


@pytest.mark.slow
def test_a_finished_cell_is_recorded_and_reported_from_its_record_alone(tmp_path, capsys):
    results = tmp_path / "results"
    f = with_results(tiny_grid(tmp_path), results)
    assert main(["experiment", "run", str(f), "--variants", "MResT", "--no-report"]) == 0
    path = results / "MResT" / "coarse" / "seed0.json"
    assert f"recorded {path}" in capsys.readouterr().out
    rec = json.loads(path.read_text())
    assert rec["format"] == "mrest.experiment-cell/1" and rec["cell"]["variant"] == "MResT"
    assert set(rec["splits"]) == {"train", "heldout-visual"}
    assert rec["identity"]["data"]["collect_key"] == rec["data"]["key"]
    assert rec["train"]["steps"] == 2 and rec["train"]["cpu"]
    # no directory of this machine in a record meant to be committed
    assert str(tmp_path) not in path.read_text()
    assert rec["vlm_pin"]["path"].startswith("<mrest package>/")
    for split in rec["splits"].values():
        # one outcome per episode of each task, as many successes as counted
        assert sum(o.count("1") for o in split["outcomes"].values()) == split["successes"]
        assert sum(len(o) for o in split["outcomes"].values()) == split["episodes"] == 1
        assert split["per_task"]["pick_up"]["episodes"] == 1 and split["weights_sha256"]

    # two variants paired per training seed: from the cell's evaluation here ...
    assert main(["experiment", "compare", str(f), "MResT", "MResT"]) == 0
    here = capsys.readouterr().out
    assert "## coarse/train: A = MResT, B = MResT (training seeds 0)" in here
    assert "| all | 1 |" in here and "no difference shown" in here
    assert main(["experiment", "compare", str(f), "MResT", "BC-Z"]) == 2
    assert "no training seed evaluated on train" in capsys.readouterr().err

    # nothing changed: archiving again rewrites nothing
    assert main(["experiment", "archive", str(f)]) == 0
    assert "0 cell record(s) written" in capsys.readouterr().out

    # the cells are gone (another machine): the tables come from the record
    moved = tmp_path / "elsewhere"
    assert main(["experiment", "report", str(f), "--out", str(moved)]) == 0
    capsys.readouterr()
    report = (moved / "report.md").read_text()
    main_table = report.split("## Main results")[1].split("##")[0]
    assert len(RATE.findall(main_table)) == 1 and "| BC-Z (bcz) | - |" in main_table
    assert "| MResT/coarse/seed0 | 2, " in report and "done (record, " in report
    assert f"Cell records in `{results}`: 1 of 2 cells;" in report
    assert (results / "report.md").read_text() == report
    # ... and from its record alone, the same
    assert main(["experiment", "compare", str(f), "MResT", "MResT", "--out", str(moved)]) == 0
    assert capsys.readouterr().out == here

    # the file now trains the cell otherwise: its record is stale, not reported
    f2 = with_results(tiny_grid(tmp_path, extra_sets='"train.lr=3e-4"'), results)
    assert main(["experiment", "report", str(f2), "--out", str(moved)]) == 0
    report = (moved / "report.md").read_text()
    assert not RATE.findall(report.split("## Main results")[1].split("##")[0])
    assert "record stale: the file now gives it other sets" in report
    assert "0 of 2 cells, 1 stale" in report

    # a damaged record is refused with its path, not read as zero
    rec["splits"]["train"]["successes"] = 7  # of 1 episode
    path.write_text(json.dumps(rec))
    assert main(["experiment", "report", str(f), "--out", str(moved)]) == 2
    assert f"cell record {str(path)!r}: split 'train'" in capsys.readouterr().err
    path.write_text("{not json")
    assert main(["experiment", "report", str(f), "--out", str(moved)]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_the_committed_paper_records_match_the_paper_file():
    from mrest.experiments.archive import read_records
    from mrest.experiments.spec import load_spec

    spec = load_spec(REPO / "experiments" / "paper.toml")
    assert spec.results == "experiments/results/paper"
    spec = load_spec(REPO / "experiments" / "paper.toml", results=str(REPO / spec.results))
    records = read_records(spec)
    assert not records.stale, records.stale
    assert records.valid, "no committed cell records"
    for cell, rec in records.valid.items():
        assert set(rec["splits"]) == set(spec.eval.splits), cell
        for split in rec["splits"].values():
            tasks = split["per_task"]
            assert sum(t["successes"] for t in tasks.values()) == split["successes"]
            assert all(t["episodes"] == spec.eval.episodes_per_task for t in tasks.values())
            assert {k: v.count("1") for k, v in split["outcomes"].items()} == {
                k: t["successes"] for k, t in tasks.items()}


def test_the_report_pairs_every_variant_with_mresT_on_the_same_episodes(tmp_path):
    """The paired table: variant minus MResT on the episodes both evaluated, with the
    discordant counts and the exact McNemar p, bold where p < 0.05 (MResT's cells stood in
    here by the committed no-third-person records, so the numbers are checked by hand)."""
    from mrest.experiments.archive import Records, read_records
    from mrest.experiments.cells import Cell
    from mrest.experiments.spec import load_spec
    from mrest.experiments.tables import paired_results, paired_table, report_markdown

    spec = load_spec(REPO / "experiments" / "paper.toml", out=str(tmp_path / "none"),
                     results=str(REPO / "experiments" / "results" / "paper"))
    committed = read_records(spec).valid
    ntp = {c: r for c, r in committed.items() if c.variant == "no-third-person"}
    assert len(ntp) == 4
    valid = {c: r for c, r in committed.items() if c.variant != "MResT"}
    valid.update({Cell("MResT", c.suite, c.seed): r for c, r in ntp.items()})
    paired = paired_results(spec, Records(valid, {}))

    by = {(r["a"], r["suite"], r["split"]): r for r in paired}
    assert all(r["b"] == "MResT" for r in paired)
    same = by[("no-third-person", "precise", "train")]["total"]  # itself: nothing discordant
    assert same["only_a"] == same["only_b"] == 0 and same["mcnemar_p"] == 1.0
    t = by[("no-force-torque", "precise", "train")]["total"]
    ft = [r for c, r in committed.items() if c.variant == "no-force-torque" and c.suite ==
          "precise"]
    assert t["episodes"] == 400 and t["a_successes"] == sum(r["splits"]["train"]["successes"]
                                                             for r in ft)
    assert ("no-wrist", "precise", "train") not in by  # no record of it: not paired
    lines = paired_table(spec, paired)
    assert lines[0] == "## Paired against MResT"
    row = next(x for x in lines if x.startswith("| no-force-torque |"))
    diff = 100 * (t["a_successes"] - t["b_successes"]) / 400
    assert f"{diff:+.1f} ({t['only_a']}/{t['only_b']}, p " in row
    assert ("**" in row) == any(r["total"]["mcnemar_p"] < 0.05 for r in paired
                                if r["a"] == "no-force-torque")
    assert not any(x.startswith("| MResT |") for x in lines)
    # and nothing to pair, no table
    assert paired_table(spec, []) == []
    text, doc = report_markdown(spec)
    assert all(r["b"] == "MResT" and r["total"]["episodes"] for r in doc["paired"])
    assert ("## Paired against MResT" in text) == bool(doc["paired"])
