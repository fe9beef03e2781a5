"""A stage timeline of one episode: when each stage ticked and how stale each action's inputs
were. Built from :class:`~mrest.runtime.stepper.TickRecord`s (simulated evaluation) or from a
runtime metrics JSON (``mrest.runtime.metrics``); drawn in videos and in reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrest.runtime.stepper import TickRecord
from mrest.streams import NS_PER_S


@dataclass
class Timeline:
    """Tick times per stage and the staleness of every input behind each action."""

    stages: list[str]
    """Stage names, upstream first; the last one outputs actions."""
    tick_ns: dict[str, list[int]] = field(default_factory=dict)
    """stage -> tick times (may be empty when only actions are known)."""
    action_tick_ns: list[int] = field(default_factory=list)
    """Tick time of every action."""
    action_staleness_ns: dict[str, list[int]] = field(default_factory=dict)
    """stream -> ``tau - capture`` of its newest sample behind each action (-1 = missing)."""
    end_ns: int = 0
    """End of the episode (x-axis limit)."""
    label: str = ""
    """What this timeline is (task, episode, seed), for titles."""

    @classmethod
    def from_records(cls, records: Sequence[TickRecord], stages: Sequence[str], end_ns: int,
                     label: str = "") -> Timeline:
        action = [r for r in records if r.stage == stages[-1]]
        streams = sorted({s for r in action for s in r.input_staleness_ns})
        return cls(list(stages),
                   {s: [r.tick_ns for r in records if r.stage == s] for s in stages},
                   [r.tick_ns for r in action],
                   {s: [r.input_staleness_ns.get(s, -1) for r in action] for s in streams},
                   int(end_ns), label)

    @classmethod
    def from_runtime_metrics(cls, metrics: dict[str, Any], label: str = "") -> Timeline:
        """From the metrics JSON of ``mrest run``: ``actions`` (tick times and staleness per
        action) and, when present, ``ticks.<stage>.tick_ns``."""
        actions = metrics["actions"]
        stages = list(metrics["stages"])
        ticks = {s: [int(x) for x in metrics.get("ticks", {}).get(s, {}).get("tick_ns", [])]
                 for s in stages}
        act = [int(x) for x in actions["tick_ns"]]
        ticks[stages[-1]] = ticks[stages[-1]] or act
        t0 = min([v[0] for v in ticks.values() if v] + ([act[0]] if act else []), default=0)
        end = max([v[-1] for v in ticks.values() if v] + ([act[-1]] if act else []), default=0)
        return cls(stages, {s: [x - t0 for x in v] for s, v in ticks.items()},
                   [x - t0 for x in act],
                   {s: [int(v) for v in vals] for s, vals in actions["staleness_ns"].items()},
                   end - t0, label)

    def to_dict(self) -> dict[str, Any]:
        return {"stages": self.stages, "tick_ns": self.tick_ns,
                "action_tick_ns": self.action_tick_ns,
                "action_staleness_ns": self.action_staleness_ns, "end_ns": self.end_ns,
                "label": self.label}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Timeline:
        return cls(list(d["stages"]), {k: list(v) for k, v in d["tick_ns"].items()},
                   list(d["action_tick_ns"]),
                   {k: list(v) for k, v in d["action_staleness_ns"].items()},
                   int(d["end_ns"]), str(d.get("label", "")))


def draw_timeline(ax_ticks: Any, ax_stale: Any, tl: Timeline, fontsize: int = 6) -> None:
    """Top axes: one row of tick marks per stage. Bottom: staleness (ms) of each action input,
    with missing inputs left as gaps."""
    end_s = max(tl.end_ns, 1) / NS_PER_S
    rows = [[t / NS_PER_S for t in tl.tick_ns.get(s, [])] for s in tl.stages]
    ax_ticks.eventplot(rows, lineoffsets=list(range(len(tl.stages))), linelengths=0.7,
                       linewidths=0.6, colors=[f"C{i}" for i in range(len(tl.stages))])
    ax_ticks.set_yticks(range(len(tl.stages)), tl.stages, fontsize=fontsize)
    ax_ticks.set_ylim(-0.6, len(tl.stages) - 0.4)
    ax_ticks.tick_params(labelsize=fontsize)
    t = np.asarray(tl.action_tick_ns, np.float64) / NS_PER_S
    for stream, vals in tl.action_staleness_ns.items():
        v = np.asarray(vals, np.float64)
        ax_stale.plot(t, np.where(v >= 0, v / 1e6, np.nan), lw=0.8, label=stream)
    ax_stale.set_ylabel("staleness ms", fontsize=fontsize)
    ax_stale.set_xlabel("time (s)", fontsize=fontsize)
    ax_stale.tick_params(labelsize=fontsize)
    if tl.action_staleness_ns:
        ax_stale.legend(fontsize=fontsize - 1, loc="upper right", ncol=2, frameon=False)
    ax_stale.set_xlim(-0.01 * end_s, 1.01 * end_s)  # ticks at t = 0 stay visible
