"""``mrest experiment run|report|archive FILE.toml``: the paper's tables from one file.

    mrest experiment run experiments/paper.toml --jobs 2   # collect/reuse, train, evaluate
    mrest experiment report experiments/paper.toml        # OUT/report.md and report.json
    mrest experiment archive experiments/paper.toml       # finished cells' records -> results
    mrest experiment compare experiments/paper.toml no-wrist MResT   # paired, per seed

Running again continues where a killed run stopped and skips finished cells
(docs/experiments.md). ``--suites``, ``--variants`` and ``--train-seeds`` run a part of the grid
into the same directory; the report always covers the whole file, with the cells done so far.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mrest.experiments.spec import ExperimentSpec


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run an experiment file (variants x suites x seeds "
                       "x splits) and write its paper-shaped tables",
                       description="Run an experiment file (docs/experiments.md): collect or "
                       "reuse each suite's data, train and evaluate every variant x suite x "
                       "training seed, resumably; report its main, spatial, temporal and "
                       "robustness tables.")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    r = _verb(verbs, "run", "collect or reuse data, train and evaluate every cell (resumable)",
              run)
    r.add_argument("--jobs", type=int, default=1,
                   help="cells run at once, each in its own process (default 1: in this one)")
    r.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    r.add_argument("--suites", type=_names, default=None, metavar="A,B",
                   help="run only these suites' cells (default: every suite of the file)")
    r.add_argument("--variants", type=_names, default=None, metavar="A,B",
                   help="run only these variants' cells (default: every variant)")
    r.add_argument("--train-seeds", type=_seeds, default=None, metavar="0,1",
                   help="run only these training seeds (default: the file's train_seeds)")
    _verb(verbs, "report", "write OUT/report.md and report.json from the cells done so far",
          report)
    _verb(verbs, "archive", "write the record of every finished cell to the file's results "
          "directory (mrest.experiments.archive)", archive)
    c = _verb(verbs, "compare", "two variants of the file on the same episodes, per training "
              "seed: paired counts and the exact McNemar test", compare)
    c.add_argument("a", metavar="A", help="variant name")
    c.add_argument("b", metavar="B", help="variant name to compare against")
    c.add_argument("--suites", type=_names, default=None, metavar="A,B",
                   help="suites to compare on (default: every suite both were evaluated on)")
    c.add_argument("--split", default=None,
                   help="split (default: the file's main_split)")


def _verb(verbs: argparse._SubParsersAction, name: str, help: str, func
          ) -> argparse.ArgumentParser:
    """A verb taking the experiment file, ``--out`` and ``--results``."""
    p = verbs.add_parser(name, help=help)
    p.add_argument("file", metavar="FILE.toml")
    p.add_argument("--out", default=None, help="output directory (default: the file's "
                   "[experiment] out)")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="cell records directory (default: the file's [experiment] results)")
    p.set_defaults(func=func)
    return p


def run(args: argparse.Namespace) -> int:
    from mrest.cli import UserError
    from mrest.experiments.runner import run_experiment
    from mrest.experiments.spec import load_spec, select_cells
    from mrest.experiments.tables import report_markdown  # noqa: F401 - see below

    # ^ loaded now, not after the cells: a grid runs for hours, and the code that records and
    # reports it must be the code it started with, whatever is edited meanwhile

    if args.jobs < 1:
        raise UserError(f"--jobs must be >= 1, got {args.jobs}")
    spec = load_spec(args.file, args.out, args.results)
    part = select_cells(spec, args.suites, args.variants, args.train_seeds)
    summary = run_experiment(part, jobs=args.jobs, log=lambda m: print(m, flush=True),
                             whole=spec)
    busy = f"{len(summary.busy)} are being run by another invocation, " if summary.busy else ""
    print(f"{len(summary.ran)} cell(s) ran, {len(summary.skipped)} were done already, {busy}"
          f"{len(summary.failed)} failed")
    for cell, why in summary.failed.items():
        print(f"  FAILED {cell}: {why}")
    if not args.no_report:
        write_report(spec)  # the whole file's tables: a part run fills in some of their cells
    return 1 if summary.failed else 0


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def _seeds(text: str) -> list[int]:
    try:
        return [int(n) for n in _names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") \
            from None


def report(args: argparse.Namespace) -> int:
    from mrest.cli import UserError
    from mrest.experiments.spec import load_spec

    spec = load_spec(args.file, args.out, args.results)
    from pathlib import Path

    if not (Path(spec.out) / "cells").is_dir() and not (
            spec.results and Path(spec.results).is_dir()):
        raise UserError(f"{spec.out!r} holds no cells yet (and there are no cell records): "
                        f"run `mrest experiment run {args.file}` first")
    write_report(spec)
    return 0


def archive(args: argparse.Namespace) -> int:
    from mrest.experiments.archive import write_records
    from mrest.experiments.spec import load_spec

    spec = load_spec(args.file, args.out, args.results)
    written = write_records(spec)
    for path in written:
        print(f"recorded {path}")
    print(f"{len(written)} cell record(s) written or updated in {spec.results}")
    return 0


def compare(args: argparse.Namespace) -> int:
    from mrest.cli import UserError
    from mrest.eval.paired import markdown
    from mrest.experiments.archive import read_records
    from mrest.experiments.spec import load_spec, select_cells
    from mrest.experiments.tables import compare_variants

    spec = load_spec(args.file, args.out, args.results)
    select_cells(spec, suites=args.suites, variants=[args.a, args.b])  # names the file has
    split = args.split or spec.eval.main_split
    if split not in spec.eval.splits:
        raise UserError(f"--split {split!r}: the file evaluates {list(spec.eval.splits)}")
    records = read_records(spec)
    found = 0
    for suite in args.suites or [s.name for s in spec.suites]:
        result = compare_variants(spec, args.a, args.b, suite, split, records)
        if result is None:
            continue
        found += 1
        seeds = ", ".join(map(str, result["train_seeds"]))
        print(f"## {suite}/{split}: A = {args.a}, B = {args.b} (training seeds {seeds})\n")
        print(markdown(result) + "\n")
    if not found:
        raise UserError(f"{args.a} and {args.b} have no training seed evaluated on {split} in "
                        "the same suite, here or in the file's records")
    return 0


def write_report(spec: ExperimentSpec) -> None:
    from pathlib import Path

    from mrest.experiments.cells import write_json
    from mrest.experiments.tables import report_markdown

    text, doc = report_markdown(spec)
    for out in [Path(spec.out)] + ([Path(spec.results)] if spec.results else []):
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.md").write_text(text)
        write_json(out / "report.json", doc)
    print(text)
    print(f"wrote report.md and report.json to {spec.out}"
          + (f" and {spec.results}" if spec.results else ""))
