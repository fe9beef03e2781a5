"""``mrest report``: paper-shaped tables and plots over the eval.json files of many runs."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="tables and plots over eval results of many runs",
                       description="Find eval.json files under RUN_DIRs and write report.md, "
                       "report.json, success.png and stage timeline plots.")
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                   help="directories searched recursively for eval.json")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mrest.eval.report import make_report
    from mrest.outputs import check_output_dir

    check_output_dir(args.out, "report")
    summary = make_report(args.run_dirs, args.out)
    print((Path(args.out) / "report.md").read_text())
    print(f"wrote {args.out}/report.md, report.json and {len(summary['plots'])} plot(s)")
    return 0
