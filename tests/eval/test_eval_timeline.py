"""Stage timelines from evaluation tick records and from runtime metrics agree."""

from __future__ import annotations

import json

from reach_env import ReachEnv, make_policy

from mrest.eval.rollout import run_episode
from mrest.eval.timeline import Timeline
from mrest.runtime.metrics import RunMetrics


def test_timeline_from_records_and_from_runtime_metrics_agree():
    env = ReachEnv()
    _res, trace = run_episode(env, make_policy(), "reach-left", 0, 3,
                              latency_s={"slow": 0.05, "mid": 0.0, "fast": 0.0},
                              record_trace=True)
    tl = Timeline.from_records(trace.records, trace.stages, trace.end_ns)
    assert [len(tl.tick_ns[s]) for s in ("slow", "mid", "fast")] == [2, 8, 30]
    # slow output only exists from 50 ms: actions before that have no third-person input
    stale = tl.action_staleness_ns["third_person_rgb"]
    assert stale[:4] == [-1] * 4 and min(s for s in stale if s >= 0) >= 50_000_000
    m = RunMetrics({s: 1.0 for s in trace.stages}, "fast")
    for r in trace.records:
        m.add(r, False, 0)
    from_metrics = Timeline.from_runtime_metrics(json.loads(json.dumps(m.summary(0.4))))
    assert from_metrics.action_tick_ns == tl.action_tick_ns
    assert from_metrics.action_staleness_ns == tl.action_staleness_ns
    assert Timeline.from_dict(tl.to_dict()) == tl
