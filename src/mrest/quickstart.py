"""``mrest quickstart``: the README's main job (collect, train, evaluate, report).

Each step runs when the part of mrest it needs exists; until then the command says which steps
it ran and which are not built yet.
"""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("quickstart", help="collect, train, evaluate and report on MT-Coarse (cpu)")
    p.add_argument("--out", default="mrest-quickstart", help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mrest.schedule import IncrementalSchedule, schedule_episode
    from mrest.streams import StageSpec

    stages = [
        StageSpec("slow", 5.0, ("third_person_rgb",)),
        StageSpec("mid", 20.0, ("wrist_rgb",), ("slow",)),
        StageSpec("fast", 75.0, ("force_torque", "proprio"), ("mid",)),
    ]
    print("mrest quickstart: only the foundation exists so far; the schedule rule runs, "
          "collection / training / evaluation are not built yet.")
    import numpy as np

    times = {"third_person_rgb": np.arange(0, 10**9, 33_333_333),
             "wrist_rgb": np.arange(0, 10**9, 33_333_333),
             "force_torque": np.arange(0, 10**9, 4_000_000),
             "proprio": np.arange(0, 10**9, 4_000_000)}
    sched = schedule_episode(stages, times, 10**9)
    inc = IncrementalSchedule(stages).run_until(10**9, times)
    print(f"schedule over 1 s: {len(sched['fast'])} fast, {len(sched['mid'])} mid, "
          f"{len(sched['slow'])} slow ticks; incremental face took {len(inc)} ticks")
    return 0
