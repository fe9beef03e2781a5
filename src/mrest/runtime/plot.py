"""Timeline plot of a runtime run: when each stage computed, and how stale each action's inputs
were. Reads the metrics JSON (``RunResult.summary(per_action=True)``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mrest.streams import NS_PER_S


def plot_run_timeline(metrics: dict[str, Any], path: str | Path, window_s: float = 1.0
                      ) -> Path:
    """Top: compute spans per stage over ``window_s`` in the middle of the run. Bottom:
    staleness of every input behind each action over the whole run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ticks = metrics.get("ticks", {})
    stages = list(metrics["stages"])
    dur = float(metrics["duration_s"])
    w0 = max(0.0, dur / 2 - window_s / 2)
    fig, (top, bot) = plt.subplots(2, 1, figsize=(9, 4.8),
                                   gridspec_kw={"height_ratios": [1, 1.4]})
    for i, s in enumerate(stages):
        t = ticks.get(s, {})
        start = np.asarray(t.get("start_ns", []), np.float64) / NS_PER_S
        end = np.asarray(t.get("end_ns", []), np.float64) / NS_PER_S
        keep = (end >= w0) & (start <= w0 + window_s)
        spans = [(a, max(b - a, 1e-4)) for a, b in zip(start[keep], end[keep], strict=True)]
        top.broken_barh(spans, (i - 0.35, 0.7), color=f"C{i}")
        tick = np.asarray(t.get("tick_ns", []), np.float64) / NS_PER_S
        tk = tick[(tick >= w0) & (tick <= w0 + window_s)]
        top.vlines(tk, i - 0.45, i + 0.45, colors="k", linewidth=0.4)
    top.set_yticks(range(len(stages)), stages)
    top.set_xlim(w0, w0 + window_s)
    top.set_xlabel("run time (s): compute spans, black = tick times")
    st = metrics["stages"]
    top.set_title(" | ".join(f"{s} {st[s]['achieved_hz']:.1f}/{st[s]['target_hz']:g} Hz, "
                             f"p99 {st[s]['latency_ms']['p99']:.1f} ms" for s in stages),
                  fontsize=8)
    acts = metrics.get("actions", {})
    t = np.asarray(acts.get("tick_ns", []), np.float64) / NS_PER_S
    for j, (s, vals) in enumerate(sorted(acts.get("staleness_ns", {}).items())):
        v = np.asarray(vals, np.float64)
        v[v < 0] = np.nan  # missing inputs show as gaps
        bot.plot(t, v / 1e6, lw=0.7, color=f"C{j + len(stages)}", label=s)
    bot.set_xlabel("run time (s)")
    bot.set_ylabel("input staleness (ms)")
    bot.legend(fontsize=7, loc="upper right")
    trip = metrics.get("trip")
    if trip:
        for ax in (bot,):
            ax.axvline(trip["t_ns"] / NS_PER_S, color="r", lw=1)
        bot.set_title(f"watchdog: {trip['cause']} ({trip['source']})", fontsize=8, color="r")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
