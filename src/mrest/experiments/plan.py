"""Planning: every cell's overrides and full resolved config, written before anything trains.

The overrides of a cell, in the order they apply on top of the preset::

    policy.kind=KIND, [experiment] sets, [suites.S] sets, the ablation preset's overrides
    (resolved against the suite's data), the variant's sets, train.seed=SEED, and the VLM pin

The VLM pin (``vlm.backend=mini vlm.path=...`` where no local CLIP is found) is what
``mrest quickstart`` and ``mrest variant`` add, so a later build of the default VLM cannot
change what a resumed cell trains with.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from mrest.experiments.cells import PLAN, Cell, CellState, canonical_sha, read_json, write_json
from mrest.experiments.spec import ExperimentError, ExperimentSpec


def all_cells(spec: ExperimentSpec) -> list[Cell]:
    """Variant-major, then suite, then training seed."""
    return [Cell(v.name, s.name, seed) for v in spec.variants for s in spec.suites
            for seed in spec.train_seeds]


def declared_overrides(spec: ExperimentSpec, cell: Cell) -> tuple[list[str], list[str]]:
    """(before, after): the overrides the file declares for ``cell`` on either side of its
    ablation's, in the order they apply (module docstring)."""
    v, s = spec.variant(cell.variant), spec.suite(cell.suite)
    return ([f"policy.kind={v.kind}", *spec.sets, *s.sets],
            [*v.sets, f"train.seed={cell.seed}"])


def cell_overrides(spec: ExperimentSpec, cell: Cell, data: dict[str, Any]) -> list[str]:
    """The overrides of ``cell`` (module docstring), without the VLM pin."""
    from mrest.data.store import Dataset
    from mrest.experiments.ablations import ablation_overrides

    before, after = declared_overrides(spec, cell)
    ablation = spec.variant(cell.variant).ablation
    if ablation:
        ds = Dataset.open(data["path"], validate=False)
        before = [*before, *ablation_overrides(ablation, ds.suite, ds.streams)]
    return [*before, *after]


def vlm_pin(preset_name: str, overrides: list[str]) -> list[str]:
    """The overrides that pin the VLM a cell with these overrides would pick: where that is
    the default ``mini`` build (no local CLIP, no path given), its directory (made available
    once, by the process that plans); [] otherwise."""
    from mrest.configs import apply_overrides, preset
    from mrest.models.factory import resolve_backend

    try:
        backend, kwargs = resolve_backend(apply_overrides(preset(preset_name), overrides).vlm)
    except ValueError as e:
        raise ExperimentError(str(e)) from None
    if backend != "mini" or kwargs.get("path"):
        return []
    from mrest.pretrain.default_build import ensure_mini_backbone

    return ["vlm.backend=mini", f"vlm.path={ensure_mini_backbone(progress=False).path}"]


def resolve_config(spec: ExperimentSpec, overrides: list[str], cell: Cell) -> dict[str, Any]:
    """The full config of a cell (validated), as a dict."""
    from mrest.configs import apply_overrides, preset

    try:
        return apply_overrides(preset(spec.preset), overrides).to_dict()
    except ValueError as e:
        raise ExperimentError(f"cell {cell.id}: {e}") from None


def data_sha(data: dict[str, Any]) -> str:
    """What identifies a cell's training data: its path, episode count and size."""
    return canonical_sha({k: data.get(k) for k in ("path", "episodes", "bytes")})


def only_new_fields_at_default(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Whether config ``new`` differs from ``old`` only by settings ``old`` lacks, each at its
    class default: a field added to the code later, whose default is the earlier behaviour
    (the project's rule for new settings), leaves a trained cell valid."""
    from mrest.configs import Config, flat_fields

    a, b = flat_fields(old), flat_fields(new)
    if not a or any(k not in b or b[k] != v for k, v in a.items()):
        return False
    defaults = flat_fields(Config().to_dict())
    return all(k in defaults and defaults[k] == v for k, v in b.items() if k not in a)


def plan_cell(spec: ExperimentSpec, cell: Cell, out: Path, data: dict[str, Any],
              revision: dict[str, Any]) -> dict[str, Any]:
    """Write (or keep) the plan of ``cell``; refuse one whose training config changed after
    it trained (its run could not continue: the message says what to delete)."""
    overrides = cell_overrides(spec, cell, data)
    overrides += vlm_pin(spec.preset, overrides)
    config = resolve_config(spec, overrides, cell)
    ev = asdict(spec.eval)
    plan = {"cell": asdict(cell), "experiment": spec.name, "data": data,
            "data_sha": data_sha(data), "overrides": overrides, "config": config,
            "config_sha": canonical_sha(config), "eval": ev, "eval_sha": canonical_sha(ev),
            "code_revision": revision}
    d = cell.directory(out)
    old = read_json(d / PLAN)
    trained = CellState(d).step("train")
    if (trained is not None and old is not None
            and trained.get("config_sha") == old.get("config_sha")
            and trained.get("data_sha") == old.get("data_sha") == plan["data_sha"]
            and only_new_fields_at_default(old.get("config") or {}, config)):
        # trained before the code gained a setting that changes nothing here: keep the config
        # it trained with (the evaluation settings still follow the file)
        plan.update({k: old[k] for k in ("config", "config_sha", "overrides")})
    if trained is not None and (trained.get("config_sha"), trained.get("data_sha")) != \
            (plan["config_sha"], plan["data_sha"]):
        raise ExperimentError(
            f"cell {cell.id} was trained with another config or dataset than the experiment "
            f"file now gives it (overrides then: {trained.get('overrides')}; now: "
            f"{overrides}; data then: {trained.get('data')}; now: {data_sha(data)}); delete "
            f"{d} to train it again, or give the changed variant a new name")
    if old is None or {k: old.get(k) for k in ("config_sha", "eval_sha", "data_sha")} != \
            {k: plan[k] for k in ("config_sha", "eval_sha", "data_sha")}:
        write_json(d / PLAN, plan)
    else:
        plan = old
    return plan
