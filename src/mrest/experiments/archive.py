"""Results records: one small JSON file per finished cell, kept where it can be committed.

A cell's directory holds its run, checkpoint and feature cache (over a GiB on a real grid), so
it stays on the machine that ran it. What the tables need of it is small: the successes of
every split, the training steps and minutes, the data and code it ran with. With
``[experiment] results = "DIR"``, ``mrest experiment run`` writes that record for every
finished cell to ``DIR/VARIANT/SUITE/seedK.json`` (``mrest experiment archive`` does it for
cells already run), and ``mrest experiment report`` reads the records of cells that are not
on this machine, so a grid filled a part at a time on different machines reports as one.

A record is used only while the experiment file still declares the cell the same way: the
same preset, kind, ablation, overrides (the file's, the suite's and the variant's), training
seed, data (the collection key of :func:`mrest.experiments.data.collect_key`, the same on
every machine) and evaluation settings (all but the worker count). A record whose cell the
file now declares otherwise is stale: the report lists it and leaves it out of the tables.
Each split keeps every episode's outcome per task in seed order (``"0110..."``), so two
variants can be compared episode by episode on the same seeds.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mrest.experiments.cells import PLAN, Cell, CellState, now, read_json, write_json
from mrest.experiments.plan import all_cells, declared_overrides
from mrest.experiments.spec import ExperimentError, ExperimentSpec

FORMAT = "mrest.experiment-cell/1"
"""The ``format`` field of a record."""


def record_path(results: Path, cell: Cell) -> Path:
    return Path(results) / cell.variant / cell.suite / f"seed{cell.seed}.json"


def identity(spec: ExperimentSpec, cell: Cell) -> dict[str, Any]:
    """What a cell's numbers depend on, as the experiment file declares it."""
    from mrest.experiments.data import collect_key

    v, s = spec.variant(cell.variant), spec.suite(cell.suite)
    data = {"collect_key": collect_key(s)} if s.collect is not None else {"data": s.data}
    return {"experiment": spec.name, "preset": spec.preset, "kind": v.kind,
            "ablation": v.ablation, "sets": [*spec.sets, *s.sets, *v.sets],
            "train_seed": cell.seed, "data": data, "eval": _eval_identity(asdict(spec.eval))}


def _eval_identity(ev: dict[str, Any]) -> dict[str, Any]:
    """Evaluation settings that change the numbers (not the worker count), as JSON has them."""
    return json.loads(json.dumps({k: val for k, val in ev.items() if k != "workers"}))


def _outcome_bits(eval_doc: dict[str, Any]) -> dict[str, str]:
    """task -> every episode's outcome of an eval.json, in episode order (``"0110..."``)."""
    rows: dict[str, list[tuple[int, bool]]] = {}
    for ep in eval_doc.get("episodes") or []:
        rows.setdefault(ep["task"], []).append((int(ep["index"]), bool(ep["success"])))
    return {t: "".join("1" if ok else "0" for _, ok in sorted(v)) for t, v in rows.items()}


def _bits_to_outcomes(bits: dict[str, str]) -> dict[tuple[str, str], bool]:
    return {(task, str(i)): b == "1" for task, row in bits.items() for i, b in enumerate(row)}


def _split_record(d: Path, step: dict[str, Any], split: str) -> dict[str, Any]:
    """One split's counts, per task, and every episode's outcome in episode order."""
    doc = read_json(d / "eval" / split / "eval.json") or {}
    per_task = {t: {"successes": int(r["successes"]), "episodes": int(r["episodes"])}
                for t, r in (doc.get("per_task") or {}).items()}
    return {"successes": int(step["successes"]), "episodes": int(step["episodes"]),
            "seed_set": step.get("seed_set"), "wall_s": step.get("wall_s"),
            "finished_at": step.get("finished_at"), "cpu": step.get("cpu"),
            "per_task": per_task,
            "outcomes": _outcome_bits(doc),
            "weights_sha256": (doc.get("checkpoint") or {}).get("weights_sha256")}


def cell_record(spec: ExperimentSpec, cell: Cell, out: Path) -> dict[str, Any] | None:
    """The record of a finished cell under ``out`` (None while it is not done). Raises
    :class:`ExperimentError` when the cell ran with settings the file no longer gives it."""
    d = cell.directory(Path(out))
    plan, state = read_json(d / PLAN), CellState(d)
    if plan is None or not state.done:
        return None
    ident = identity(spec, cell)
    why = _ran_otherwise(spec, cell, plan, ident)
    if why:
        raise ExperimentError(f"cell {cell.id} in {d} ran with other {why} than the "
                              "experiment file gives it now; not recorded")
    tr = state.step("train") or {}
    data = plan.get("data") or {}
    declared, pin = split_vlm_pin(plan.get("overrides") or [])
    return {"format": FORMAT, "cell": asdict(cell), "identity": ident,
            "data": {k: data.get(k) for k in ("key", "episodes", "train_episodes", "bytes",
                                              "collect_wall_s")},
            "overrides": declared, "vlm_pin": pin, "code_revision": plan.get("code_revision"),
            "train": {k: tr.get(k) for k in ("steps", "epochs", "last_loss", "samples_per_s",
                                             "wall_s", "finished_at", "cpu")},
            "splits": {sp: _split_record(d, state.step(f"eval/{sp}") or {}, sp)
                       for sp in spec.eval.splits if state.step(f"eval/{sp}") is not None},
            "recorded_at": now()}


def split_vlm_pin(overrides: list[str]) -> tuple[list[str], dict[str, str] | None]:
    """(the declared overrides, the VLM pin of :func:`mrest.experiments.plan.vlm_pin` or None).
    The pin's path is given inside the installed package where it lies there, so a record
    names no directory of the machine that ran it."""
    ov = list(overrides)
    if not (len(ov) >= 2 and ov[-1].startswith("vlm.path=") and ov[-2] == "vlm.backend=mini"):
        return ov, None
    import mrest

    path = Path(ov[-1].split("=", 1)[1])
    package = Path(mrest.__file__).resolve().parent
    try:
        shown = f"<mrest package>/{path.resolve().relative_to(package)}"
    except ValueError:
        shown = str(path)
    return ov[:-2], {"backend": "mini", "path": shown}


def _ran_otherwise(spec: ExperimentSpec, cell: Cell, plan: dict[str, Any],
                   ident: dict[str, Any]) -> str:
    """What the cell ran with that the file no longer declares ('' when nothing)."""
    if _eval_identity(plan["eval"]) != ident["eval"]:
        return "evaluation settings"
    key = (plan.get("data") or {}).get("key")
    if "collect_key" in ident["data"] and key != ident["data"]["collect_key"]:
        return "data"
    ov, _ = split_vlm_pin(plan.get("overrides") or [])
    head, tail = declared_overrides(spec, cell)
    middle = ov[len(head):len(ov) - len(tail)]  # the ablation's, resolved against the data
    if (ov[:len(head)] != head or ov[len(ov) - len(tail):] != tail
            or bool(middle) != bool(spec.variant(cell.variant).ablation)):
        return "overrides"
    return ""


def write_records(spec: ExperimentSpec, log=print) -> list[Path]:
    """Write the record of every finished cell of ``spec`` on this machine into
    ``spec.results``; the files written. A cell that cannot be recorded is said and skipped."""
    if spec.results is None:
        raise ExperimentError(f"{spec.source or 'experiment'}: no [experiment] results "
                              "directory to write records to")
    written = []
    for c in all_cells(spec):
        try:
            rec = cell_record(spec, c, Path(spec.out))
        except ExperimentError as e:
            log(str(e))
            continue
        if rec is None:
            continue
        path = record_path(Path(spec.results), c)
        old = read_json(path) if path.is_file() else None
        if old is not None and {k: v for k, v in old.items() if k != "recorded_at"} == \
                {k: v for k, v in rec.items() if k != "recorded_at"}:
            continue  # unchanged: keep the file (and its git history) as it is
        write_json(path, rec)
        written.append(path)
    return written


@dataclass
class Records:
    """The records of an experiment's cells found in its results directory."""

    valid: dict[Cell, dict[str, Any]]
    """Cells whose record matches what the file declares."""
    stale: dict[Cell, str]
    """Cells whose record the file now declares otherwise: why."""


def read_records(spec: ExperimentSpec) -> Records:
    """Every record of ``spec``'s cells in ``spec.results`` (none when it is not set)."""
    found = Records({}, {})
    if spec.results is None:
        return found
    for c in all_cells(spec):
        path = record_path(Path(spec.results), c)
        if not path.is_file():
            continue
        rec = _load(path)
        want = identity(spec, c)
        if rec.get("identity") != want:
            diff = sorted(k for k in set(want) | set(rec.get("identity") or {})
                          if want.get(k) != (rec.get("identity") or {}).get(k))
            found.stale[c] = f"the file now gives it other {', '.join(diff)}"
        else:
            found.valid[c] = rec
    return found


def _load(path: Path) -> dict[str, Any]:
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ExperimentError(f"cell record {str(path)!r} cannot be read: {e}") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise ExperimentError(f"cell record {str(path)!r} is not a {FORMAT} record")
    for sp, r in (rec.get("splits") or {}).items():
        if not (isinstance(r, dict) and isinstance(r.get("successes"), int)
                and isinstance(r.get("episodes"), int) and 0 <= r["successes"] <= r["episodes"]):
            raise ExperimentError(f"cell record {str(path)!r}: split {sp!r} needs integer "
                                  "successes <= episodes")
    return rec


def record_used(records: Records | None, cell: Cell, state: CellState) -> dict[str, Any] | None:
    """The record that stands for ``cell``: none where the cell was trained on this machine
    (one trained policy per cell: its splits never mix with a record's)."""
    if records is None or state.step("train") is not None:
        return None
    return records.valid.get(cell)


def record_outcomes(rec: dict[str, Any], split: str) -> dict[tuple[str, str], bool]:
    """(task, episode index) -> success of one split of a record."""
    return _bits_to_outcomes(((rec.get("splits") or {}).get(split) or {}).get("outcomes") or {})


def cell_outcomes(spec: ExperimentSpec, cell: Cell, split: str, records: Records
                  ) -> dict[tuple[str, str], bool] | None:
    """(task, episode index) -> success of one split of ``cell``: from its evaluation on this
    machine, else from its record; None where neither has that split."""
    d = cell.directory(Path(spec.out))
    state = CellState(d)
    rec = record_used(records, cell, state)
    if rec is not None:
        return record_outcomes(rec, split) if split in (rec.get("splits") or {}) else None
    if state.step(f"eval/{split}") is None:
        return None
    return _bits_to_outcomes(_outcome_bits(read_json(d / "eval" / split / "eval.json") or {}))
