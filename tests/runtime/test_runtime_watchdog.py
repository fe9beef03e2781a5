"""Watchdog rules on a virtual clock: exact limits, first trip wins."""

from __future__ import annotations

import numpy as np

from mrest.runtime.buffers import StreamBuffer
from mrest.runtime.watchdog import Watchdog, WatchdogConfig
from mrest.streams import StreamKind, StreamSpec

FT = StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0)
CAM = StreamSpec("cam", StreamKind.RGB, (4, 4, 3), "uint8", 30.0)


def test_stream_trips_exactly_past_three_periods() -> None:
    ft = StreamBuffer(FT, 16)
    dog = Watchdog(WatchdogConfig(startup_grace_s=0.0), {"force_torque": ft})
    ft.write(100_000_000, np.zeros(6, np.float32))
    limit = 3 * 4_000_000
    assert dog.check_streams(100_000_000 + limit) is None
    trip = dog.check_streams(100_000_000 + limit + 1)
    assert trip is not None and (trip.cause, trip.source) == ("stale_stream", "force_torque")


def test_never_published_stream_trips_after_grace_and_first_trip_wins() -> None:
    bufs = {"cam": StreamBuffer(CAM, 8), "force_torque": StreamBuffer(FT, 8)}
    dog = Watchdog(WatchdogConfig(startup_grace_s=0.5), bufs, required=("cam",))
    bufs["force_torque"].write(0, np.zeros(6, np.float32))
    edge = 500_000_000 + dog.stale_limit_ns("cam")  # grace + 3 periods, about 0.6 s
    assert dog.check_streams(edge) is None
    first = dog.check_streams(edge + 1)
    assert first is not None and first.source == "cam"
    later = dog.note_error("fast", RuntimeError("boom"), 700_000_000)
    assert later is first


def test_deadline_misses_must_be_consecutive() -> None:
    dog = Watchdog(WatchdogConfig(max_consecutive_misses=3), {})
    pattern = [True, True, False, True, True]
    assert all(dog.note_tick("slow", m, i) is None for i, m in enumerate(pattern))
    trip = dog.note_tick("slow", True, 9)
    assert trip is not None and trip.cause == "deadline_misses" and trip.source == "slow"
