"""Stream and stage specs: validation and JSON round trips (datasets and checkpoints hold them)."""

from __future__ import annotations

import json

import pytest

from mrest.errors import ConfigError
from mrest.streams import (
    StageSpec,
    StreamKind,
    StreamSpec,
    parse_stage_values,
    validate_stages,
    with_latencies,
)


def test_stream_spec_round_trips_through_json():
    s = StreamSpec("wrist_rgb", StreamKind.RGB, (64, 64, 3), "uint8", 30.0)
    back = StreamSpec.from_dict(json.loads(json.dumps(s.to_dict())))
    assert back == s
    assert s.period_ns == 33_333_333


def test_stage_spec_round_trips_through_json():
    st = StageSpec("fast", 75.0, ("force_torque", "proprio"), ("mid",), 0.005, {"force_torque": 4})
    assert StageSpec.from_dict(json.loads(json.dumps(st.to_dict()))) == st
    assert st.window("force_torque") == 4 and st.window("proprio") == 1


@pytest.mark.parametrize(
    "bad",
    [
        {"name": "x", "kind": "rgb", "shape": [1], "dtype": "uint8", "rate_hz": 0},
        {"name": "x", "kind": "sonar", "shape": [1], "dtype": "uint8", "rate_hz": 1},
        {"name": "x", "kind": "rgb", "shape": [1], "dtype": "notadtype", "rate_hz": 1},
        {"name": "x", "kind": "rgb", "shape": [1], "dtype": "uint8"},
    ],
)
def test_invalid_stream_spec_names_the_problem(bad):
    with pytest.raises(ValueError, match="stream spec"):
        StreamSpec.from_dict(bad)


def test_validate_stages_checks_order_and_streams():
    streams = {"cam": StreamSpec("cam", "rgb", (2, 2, 3), "uint8", 30.0)}
    ok = [StageSpec("slow", 5.0, ("cam",)), StageSpec("fast", 75.0, (), ("slow",))]
    validate_stages(ok, streams)
    with pytest.raises(ValueError, match="'lidar'"):
        validate_stages([StageSpec("slow", 5.0, ("lidar",))], streams)
    with pytest.raises(ValueError, match="duplicate"):
        validate_stages([StageSpec("a", 5.0), StageSpec("a", 5.0)])
    with pytest.raises(ValueError, match="history"):
        StageSpec("a", 5.0, ("cam",), history={"other": 2})


def test_with_latencies_sets_only_named_stages():
    stages = (StageSpec("slow", 5.0), StageSpec("fast", 75.0, (), ("slow",)))
    out = with_latencies(stages, {"slow": 0.12})
    assert out[0].latency_ns == 120_000_000 and out[1].latency_s == 0.0
    with pytest.raises(ValueError, match="unknown"):
        with_latencies(stages, {"nope": 1.0})


def test_parse_stage_values_reads_assignments_and_names_bad_items():
    positive = lambda v: v > 0  # noqa: E731
    assert parse_stage_values(["fast=200", "mid=20.5"], "--rate", "STAGE=HZ", positive) == {
        "fast": 200.0, "mid": 20.5}
    for bad in ("fast", "=5", "fast=abc", "fast=0"):
        with pytest.raises(ConfigError, match=rf"--rate '{bad}': expected STAGE=HZ"):
            parse_stage_values([bad], "--rate", "STAGE=HZ", positive)
