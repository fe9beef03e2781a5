"""The paper-shaped tables of an experiment, from its cells' recorded evaluations.

    main        variants x suites (the main split)
    spatial     MResT without the wrist camera / the third-person camera / force-torque
    temporal    multi-rate against single-rate 5 Hz and 20 Hz
    robustness  variants x (suite, split): train, held-out visual, held-out geometry
    paired      every other variant against MResT on the same episodes (McNemar)

A variant is a row of the tables its ``tables`` list names. Each cell reads
``success [Wilson 95%] (successes/episodes); seeds min-max``: the success rate pooled over
every training seed's episodes (every seed has the same episodes), the Wilson 95% interval of
that count, and the spread of the per-seed success rates; a cell with fewer seeds than the
experiment's says so. Where the experiment file gives the paper's number for a cell, a
``paper`` column stands beside it. The cells table lists what each cell trained on, how long
it took and the code revision that planned it. A cell that is not on this machine is read
from its record in the experiment's ``results`` directory when there is one
(:mod:`mrest.experiments.archive`); the cells table says which cells came from records.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.eval.paired import pair_outcomes
from mrest.eval.stats import wilson_interval
from mrest.experiments.archive import Records, cell_outcomes, read_records, record_used
from mrest.experiments.cells import PLAN, Cell, CellState, read_json
from mrest.experiments.plan import all_cells
from mrest.experiments.spec import ExperimentSpec

TITLES = {"main": "Main results", "spatial": "Spatial resolution ablations",
          "temporal": "Temporal resolution ablations",
          "robustness": "Robustness: train vs held-out splits"}


@dataclass
class Measured:
    """One (variant, suite, split) over the training seeds evaluated so far."""

    seeds: list[int] = field(default_factory=list)
    successes: list[int] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)

    @property
    def rate(self) -> float:
        n = sum(self.episodes)
        return sum(self.successes) / n if n else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(sum(self.successes), sum(self.episodes))

    @property
    def per_seed(self) -> list[float]:
        return [s / n for s, n in zip(self.successes, self.episodes, strict=True)]

    def to_dict(self) -> dict[str, Any]:
        return {"seeds": self.seeds, "successes": self.successes, "episodes": self.episodes,
                "rate": self.rate, "interval95": list(self.interval),
                "per_seed": self.per_seed}


def collect_results(spec: ExperimentSpec, records: Records | None = None
                    ) -> dict[tuple[str, str, str], Measured]:
    """(variant, suite, split) -> what the cells recorded: a split evaluated on this machine,
    else the cell's record in ``records``."""
    out: dict[tuple[str, str, str], Measured] = {}
    for c in all_cells(spec):
        state = CellState(c.directory(Path(spec.out)))
        archived = record_used(records, c, state) or {}
        for split in spec.eval.splits:
            ev = state.step(f"eval/{split}") or (archived.get("splits") or {}).get(split)
            if ev is None:
                continue
            m = out.setdefault((c.variant, c.suite, split), Measured())
            m.seeds.append(c.seed)
            m.successes.append(int(ev["successes"]))
            m.episodes.append(int(ev["episodes"]))
    return out


def format_measured(m: Measured | None, n_seeds: int) -> str:
    """``38.0 [30.6, 46.0] (57/150); seeds 34.0-42.0`` (or ``-`` when nothing is measured)."""
    if m is None or not m.episodes:
        return "-"
    lo, hi = m.interval
    text = (f"{100 * m.rate:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] "
            f"({sum(m.successes)}/{sum(m.episodes)})")
    per = m.per_seed
    text += (f"; seeds {100 * min(per):.1f}-{100 * max(per):.1f}" if len(per) > 1
             else "; 1 seed")
    if len(per) < n_seeds:
        text += f" ({len(per)} of {n_seeds} seeds)"
    return text


def _columns(spec: ExperimentSpec, table: str) -> list[tuple[str, str, str]]:
    """(header, suite, split) of a table's measured columns."""
    if table == "robustness":
        return [(f"{s.name}: {sp}", s.name, sp) for s in spec.suites for sp in spec.eval.splits]
    return [(s.name, s.name, spec.eval.main_split) for s in spec.suites]


def paper_key(spec: ExperimentSpec, suite: str, split: str) -> list[str]:
    """The ``paper`` keys that can give a cell's number (``suite`` means the main split)."""
    keys = [f"{suite}/{split}"]
    return keys + [suite] if split == spec.eval.main_split else keys


def paper_value(spec: ExperimentSpec, variant: str, suite: str, split: str) -> float | None:
    paper = spec.variant(variant).paper
    return next((paper[k] for k in paper_key(spec, suite, split) if k in paper), None)


def render_table(spec: ExperimentSpec, table: str,
                 results: dict[tuple[str, str, str], Measured]) -> list[str]:
    """One table's markdown lines (empty when no variant is in it)."""
    rows = [v for v in spec.variants if table in v.tables]
    if not rows:
        return []
    cols = _columns(spec, table)
    with_paper = {(s, sp) for _, s, sp in cols
                  if any(paper_value(spec, v.name, s, sp) is not None for v in rows)}
    head, align = ["variant"], ["---"]
    for name, s, sp in cols:
        head.append(name)
        align.append("---")
        if (s, sp) in with_paper:
            head.append("paper")
            align.append("---:")
    lines = [f"## {TITLES[table]}", "", "| " + " | ".join(head) + " |",
             "|" + "|".join(align) + "|"]
    for v in rows:
        cells = [v.name + (f" ({v.ablation})" if v.ablation else
                           "" if v.kind == "mrest" else f" ({v.kind})")]
        for _, s, sp in cols:
            cells.append(format_measured(results.get((v.name, s, sp)), len(spec.train_seeds)))
            if (s, sp) in with_paper:
                p = paper_value(spec, v.name, s, sp)
                cells.append("-" if p is None else f"{p:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def reference_variant(spec: ExperimentSpec) -> str | None:
    """The variant the others are paired against: the file's first MResT without an
    ablation."""
    return next((v.name for v in spec.variants if v.kind == "mrest" and not v.ablation), None)


def paired_results(spec: ExperimentSpec, records: Records) -> list[dict[str, Any]]:
    """Every variant against the reference on every (suite, split) both have evaluated for
    at least one training seed: :func:`compare_variants` of the two."""
    ref = reference_variant(spec)
    seen: dict[tuple[Cell, str], dict[tuple[str, str], bool] | None] = {}

    def read_once(cell: Cell, split: str) -> dict[tuple[str, str], bool] | None:
        # the reference's outcomes are paired with every variant: read each eval.json once
        if (cell, split) not in seen:
            seen[cell, split] = cell_outcomes(spec, cell, split, records)
        return seen[cell, split]

    out = []
    for v in spec.variants:
        if ref is None or v.name == ref:
            continue
        for s in spec.suites:
            for split in spec.eval.splits:
                r = compare_variants(spec, v.name, ref, s.name, split, records, read_once)
                if r is not None:
                    out.append(r)
    return out


def format_paired(total: dict[str, Any]) -> str:
    """``-6.3 (19/38, p 0.017)``: A minus B in points, episodes only A / only B solved, the
    exact McNemar p-value; bold where p < 0.05."""
    n = total["episodes"]
    diff = 100 * (total["a_successes"] - total["b_successes"]) / n if n else math.nan
    text = f"{diff:+.1f} ({total['only_a']}/{total['only_b']}, p {total['mcnemar_p']:.2g})"
    return f"**{text}**" if total["mcnemar_p"] < 0.05 else text


def paired_table(spec: ExperimentSpec, paired: list[dict[str, Any]]) -> list[str]:
    """The markdown of :func:`paired_results` (empty when nothing is paired)."""
    if not paired:
        return []
    ref = paired[0]["b"]
    cols = [(s.name, sp) for s in spec.suites for sp in spec.eval.splits
            if any(r["suite"] == s.name and r["split"] == sp for r in paired)]
    by = {(r["a"], r["suite"], r["split"]): r for r in paired}
    lines = [f"## Paired against {ref}", "",
             f"Variant minus {ref} (points of success rate) on the episodes both evaluated, "
             "paired within each training seed both have: (episodes only the variant solved/"
             f"only {ref} solved, exact McNemar p); **bold** where p < 0.05. The p-value "
             "is over episodes, for these trained policies: how much training seeds differ "
             "is the tables' per-seed spread. `mrest experiment compare` gives the per-task "
             "counts.", "",
             "| variant | " + " | ".join(f"{s}: {sp}" for s, sp in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for v in spec.variants:
        if not any(key[0] == v.name for key in by):
            continue
        cells = []
        for s, sp in cols:
            r = by.get((v.name, s, sp))
            cells.append("-" if r is None else format_paired(r["total"])
                         + (f" (seeds {', '.join(map(str, r['train_seeds']))})"
                            if len(r["train_seeds"]) < len(spec.train_seeds) else ""))
        lines.append(f"| {v.name} | " + " | ".join(cells) + " |")
    return lines + [""]


def cells_table(spec: ExperimentSpec, records: Records | None = None) -> list[str]:
    """What every cell trained on, its wall times and the code that planned it."""
    records = records or Records({}, {})
    lines = ["## Cells", "", "| cell | data (episodes, MiB) | train (steps, min) | "
             "eval (min) | code | status |", "|---|---|---|---|---|---|"]
    for c in all_cells(spec):
        d = c.directory(Path(spec.out))
        plan, state = read_json(d / PLAN) or {}, CellState(d)
        rec = record_used(records, c, state)
        if rec is not None:  # not trained here: what its record says
            plan = {"data": rec.get("data"), "code_revision": rec.get("code_revision")}
        data = plan.get("data") or {}
        tr = state.step("train") or (rec or {}).get("train") or {}
        evs = [state.step(f"eval/{sp}") or ((rec or {}).get("splits") or {}).get(sp) or {}
               for sp in spec.eval.splits]
        rev = plan.get("code_revision") or {}
        code = (rev.get("git") or "")[:10] or rev.get("version", "?")
        if rev.get("dirty"):
            code += "+dirty"
        status = "done" if state.done else ("trained" if tr and rec is None else
                                            "training" if state.step("train_progress")
                                            else "pending")
        if rec is not None:
            status = f"done (record, {tr.get('cpu') or 'CPU not recorded'})"
        elif c in records.stale and not state.done:
            status += f"; record stale: {records.stale[c]}"
        lines.append(
            f"| {c.id} | {data.get('episodes', '-')}, "
            f"{data.get('bytes', 0) / 2**20:.1f} | "
            + (f"{tr['steps']}, {tr['wall_s'] / 60:.1f}" if tr else "-") + " | "
            + (f"{sum(e.get('wall_s', 0.0) for e in evs) / 60:.1f}" if any(evs) else "-")
            + f" | {code} | {status} |")
    return lines + [""]


def report_markdown(spec: ExperimentSpec) -> tuple[str, dict[str, Any]]:
    """(report.md text, report.json content) of the experiment's results so far."""
    records = read_records(spec)
    results = collect_results(spec, records)
    e = spec.eval
    lines = [f"# Experiment {spec.name}", "",
             f"Success rate (%) on {e.seed_set} episode seeds, {e.episodes_per_task} per task "
             f"and split, per training seed ({', '.join(map(str, spec.train_seeds))}; preset "
             f"`{spec.preset}`): pooled over seeds [Wilson 95% interval] (successes/episodes); "
             "seeds min-max of the per-seed rates. `paper`: the paper's figure where the "
             f"experiment file gives it. From `{spec.source}`.", ""]
    if spec.results is not None:
        lines += [f"Cell records in `{spec.results}`: {len(records.valid)} of "
                  f"{len(all_cells(spec))} cells" + (f", {len(records.stale)} stale" if
                                                    records.stale else "")
                  + "; a cell with neither a record nor a run here reads `-`.", ""]
    for table in TITLES:
        lines += render_table(spec, table, results)
    paired = paired_results(spec, records)
    lines += paired_table(spec, paired)
    lines += cells_table(spec, records)
    doc = {"experiment": spec.name, "source": spec.source,
           "results": [{"variant": v, "suite": s, "split": sp, **m.to_dict(),
                        "paper": paper_value(spec, v, s, sp)}
                       for (v, s, sp), m in sorted(results.items())],
           "paired": [{k: r[k] for k in ("a", "b", "suite", "split", "train_seeds", "total")}
                      for r in paired]}
    return "\n".join(lines), doc


def compare_variants(spec: ExperimentSpec, a: str, b: str, suite: str, split: str,
                     records: Records,
                     read: Callable[[Cell, str], dict[tuple[str, str], bool] | None] | None
                     = None) -> dict[str, Any] | None:
    """Variant ``a`` against ``b`` on one suite and split, paired episode by episode within
    each training seed both have evaluated (None when there is no such seed). ``read``
    gives a cell's outcomes on a split (default :func:`cell_outcomes` from ``records``)."""
    read = read or (lambda cell, sp: cell_outcomes(spec, cell, sp, records))
    pairs, seeds = [], []
    for seed in spec.train_seeds:
        oa = read(Cell(a, suite, seed), split)
        ob = read(Cell(b, suite, seed), split)
        if oa and ob:
            pairs.append((oa, ob))
            seeds.append(seed)
    if not pairs:
        return None
    return {"a": a, "b": b, "suite": suite, "split": split, "train_seeds": seeds,
            **pair_outcomes(pairs)}
