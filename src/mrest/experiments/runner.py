"""``mrest experiment run FILE.toml``: data, then every cell, resumable and in parallel.

1. Each suite's data is collected or reused (:mod:`mrest.experiments.data`).
2. Every cell is planned (:mod:`mrest.experiments.plan`): its overrides and full config are
   written to ``cell.json`` before anything trains.
3. Cells not done run, one at a time in this process (``jobs=1``) or up to ``jobs`` at a time,
   each in its own process (``python -m mrest.experiments.cell DIR``, output in its
   ``log.txt``). A cell already done is skipped; one killed midway continues where it stopped
   (:mod:`mrest.experiments.cell`). A failed cell does not stop the others; the run then
   returns the failures.

4. With ``[experiment] results``, every finished cell's record is written there
   (:mod:`mrest.experiments.archive`).

``OUT/experiment.json`` records the experiment file, the code revision of every invocation
and its start and end; invocations that run parts of one grid side by side each add their own
entry (the file is updated under a lock). A cell another invocation is running is left to it
(:class:`mrest.experiments.cell.CellBusy`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mrest.experiments.cells import (
    LOG,
    Cell,
    CellState,
    code_revision,
    file_lock,
    now,
    read_json,
    write_json,
)
from mrest.experiments.spec import ExperimentSpec

KIND = "experiment"
"""The output kind of an experiment directory (:mod:`mrest.outputs`)."""


@dataclass
class RunSummary:
    """What one invocation did."""

    skipped: list[str] = field(default_factory=list)
    """Cells that were done already."""
    ran: list[str] = field(default_factory=list)
    """Cells that ran to the end now."""
    failed: dict[str, str] = field(default_factory=dict)
    """cell -> why it failed."""
    busy: list[str] = field(default_factory=list)
    """Cells another invocation was running (left to it)."""


def data_cache(spec: ExperimentSpec) -> Path:
    return Path(spec.data_cache) if spec.data_cache else Path(spec.out) / "data"


def run_experiment(spec: ExperimentSpec, jobs: int = 1, log=print,
                   whole: ExperimentSpec | None = None) -> RunSummary:
    """Run (or continue) every cell of ``spec``; see the module docstring. ``whole`` is the
    experiment file when ``spec`` is a part of it (:func:`mrest.experiments.spec.select_cells`),
    which is what ``experiment.json`` records as the spec."""
    from mrest.experiments.archive import write_records  # before the cells, see commands.run
    from mrest.experiments.data import prepare_data
    from mrest.experiments.plan import all_cells, plan_cell
    from mrest.outputs import claim_output_dir

    out = claim_output_dir(spec.out, KIND)
    revision = code_revision()
    cells = all_cells(spec)
    entry = {"started_at": now(), "pid": os.getpid(), "code_revision": revision,
             "argv": list(sys.argv), "cells": [c.id for c in cells]}
    _update_record(out, whole or spec, lambda runs: runs.append(entry))
    data = {s.name: prepare_data(s, data_cache(spec), log) for s in spec.suites}
    for c in cells:
        plan_cell(spec, c, out, data[c.suite], revision)
    summary = RunSummary()
    todo = []
    for c in cells:
        if CellState(c.directory(out)).done:
            summary.skipped.append(c.id)
            log(f"cell {c.id}: done already, skipping")
        else:
            todo.append(c)
    if jobs <= 1:
        _run_here(todo, out, summary, log)
    else:
        _run_processes(todo, out, jobs, summary, log)
    if spec.results is not None:
        for path in write_records(spec, log):
            log(f"recorded {path}")
    done = {"finished_at": now(), "summary": asdict(summary)}

    def finish(runs: list[dict]) -> None:
        mine = next((r for r in runs if (r.get("started_at"), r.get("pid")) ==
                     (entry["started_at"], entry["pid"])), None)
        if mine is None:  # the record was deleted while this ran: start it again
            runs.append(mine := entry)
        mine.update(done)

    _update_record(out, whole or spec, finish)
    return summary


def _update_record(out: Path, spec: ExperimentSpec, change) -> None:
    """Read ``OUT/experiment.json``, record ``spec`` as the file's latest, ``change(runs)``,
    write it back, all under a lock (two invocations may share the directory)."""
    with file_lock(out / ".experiment.lock"):
        record = read_json(out / "experiment.json") or {"name": spec.name, "runs": []}
        record["spec"] = asdict(spec)
        change(record["runs"])
        write_json(out / "experiment.json", record)


def _run_here(cells: list[Cell], out: Path, summary: RunSummary, log) -> None:
    from mrest.experiments.cell import CellBusy, run_cell

    for c in cells:
        try:
            run_cell(c.directory(out), log)
            summary.ran.append(c.id)
        except CellBusy:
            summary.busy.append(c.id)
            log(f"cell {c.id}: another invocation is running it, leaving it to that one")
        except Exception as e:  # noqa: BLE001 - one failed cell must not stop the others
            summary.failed[c.id] = f"{type(e).__name__}: {e}"
            log(f"cell {c.id}: FAILED ({type(e).__name__}: {e})")
            (c.directory(out) / LOG).write_text(traceback.format_exc())


def _run_processes(cells: list[Cell], out: Path, jobs: int, summary: RunSummary,
                   log) -> None:
    """Up to ``jobs`` cells at a time, each in its own process."""
    from mrest.experiments.cell import BUSY_EXIT

    queue = list(cells)
    running: dict[str, tuple[subprocess.Popen, Cell]] = {}
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    while queue or running:
        while queue and len(running) < jobs:
            c = queue.pop(0)
            d = c.directory(out)
            with open(d / LOG, "a") as f:
                proc = subprocess.Popen([sys.executable, "-m", "mrest.experiments.cell", str(d)],
                                        stdout=f, stderr=subprocess.STDOUT, env=env)
            running[c.id] = (proc, c)
            log(f"cell {c.id}: started (pid {proc.pid}, log {d / LOG})")
        time.sleep(0.5)
        for cid, (proc, c) in list(running.items()):
            rc = proc.poll()
            if rc is None:
                continue
            del running[cid]
            if rc == 0 and CellState(c.directory(out)).done:
                summary.ran.append(cid)
                log(f"cell {cid}: done")
            elif rc == BUSY_EXIT:
                summary.busy.append(cid)
                log(f"cell {cid}: another invocation is running it, leaving it to that one")
            else:
                summary.failed[cid] = f"exit code {rc} (see {c.directory(out) / LOG})"
                log(f"cell {cid}: FAILED, exit code {rc}; see {c.directory(out) / LOG}")
