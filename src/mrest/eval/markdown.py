"""``eval.md``: the human-readable face of one ``eval.json``."""

from __future__ import annotations

from typing import Any

from mrest.eval.stats import format_rate


def eval_markdown(d: dict[str, Any]) -> str:
    ck = d["checkpoint"]
    lat = d["latency"]
    lat_text = ("stage specs as trained" if not lat["latency_ms"] else
                ", ".join(f"{s} {ms:g} ms" for s, ms in lat["latency_ms"].items())
                + f" ({lat['source']})")
    seed_set = d.get("seed_set", "validation")
    total = sum(t["episodes"] for t in d["per_task"].values())
    wins = sum(t["successes"] for t in d["per_task"].values())
    lines = [
        f"# Evaluation: {d['suite']} / {d['split']}",
        "",
        f"**Mean success: {format_rate(wins, total)}** (Wilson 95% interval) over "
        f"{len(d['per_task'])} tasks x {d['episodes_per_task']} episodes, {seed_set} episode "
        f"seeds (seed {d['seed']}).",
        "",
        f"- checkpoint: `{ck['path'] or ck['method']}` (method `{ck['method']}`, train seed "
        f"{ck['train_seed']}, weights sha256 `{(ck['weights_sha256'] or '-')[:12]}`)",
        f"- latency: {lat_text}",
        f"- eval config sha256 `{d['config_sha256'][:12]}`; wall {d['timing']['wall_s']:.1f} s "
        f"with {d['timing']['workers']} worker(s)",
        "",
        "| task | success [95% interval] (count) | example instruction |",
        "|---|---:|---|",
    ]
    for task, t in d["per_task"].items():
        lines.append(f"| {task} | {format_rate(t['successes'], t['episodes'])} | "
                     f"{t['instruction_example']} |")
    if d.get("videos"):
        lines += ["", "Videos: " + ", ".join(f"`{v}`" for v in d["videos"])]
    return "\n".join(lines) + "\n"
