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


# --- limits derived from the stage that reads the stream ------------------------------------

def _fast_reader_dog(**cfg) -> tuple[Watchdog, StreamBuffer]:
    ft = StreamBuffer(FT, 64)
    dog = Watchdog(WatchdogConfig(startup_grace_s=0.0, **cfg), {"force_torque": ft},
                   readers={"force_torque": ("fast", 75.0)})
    return dog, ft


def test_default_limits_follow_the_fastest_reader_with_the_stream_period_as_floor() -> None:
    from mrest.runtime.executor import stream_readers
    from mrest.streams import StageSpec

    stages = (StageSpec("slow", 5.0, ("cam",)), StageSpec("fast", 75.0, ("force_torque",)),
              StageSpec("turbo", 200.0, ("cam",)))
    readers = stream_readers(stages)
    assert readers == {"cam": ("turbo", 200.0), "force_torque": ("fast", 75.0)}
    bufs = {"cam": StreamBuffer(CAM, 8), "force_torque": StreamBuffer(FT, 8)}
    dog = Watchdog(WatchdogConfig(), bufs, readers=readers)
    assert dog.stale_limit_ns("force_torque") == 40_000_000  # 3 ticks at 75 Hz, not 12 ms
    assert dog.stale_limit_ns("cam") == 3 * CAM.period_ns  # 3 frames > 3 ticks at 200 Hz
    dog = Watchdog(WatchdogConfig(stale_limits_ms={"force_torque": 25.0}), bufs, readers=readers)
    assert dog.stale_limit_ns("force_torque") == 25_000_000


def test_ordinary_delivery_jitter_does_not_trip() -> None:
    """250 Hz samples that reach the runtime late and in bursts (stalls up to ~15 ms, as a
    non-real-time kernel gives now and then), checked every 2 ms for 20 s of virtual time."""
    dog, ft = _fast_reader_dog()
    rng = np.random.default_rng(0)
    period, t_end = 4_000_000, 20_000_000_000
    capture = np.arange(0, t_end, period)
    delay = rng.uniform(0.1e6, 2e6, capture.size)  # ordinary delivery delay
    stalls = rng.choice(capture.size, 200, replace=False)  # 200 stalls of 10-15 ms
    for i in stalls:
        delay[i:i + 4] = np.maximum(delay[i:i + 4], rng.uniform(10e6, 15e6))
    arrive = np.maximum.accumulate(capture + delay)  # delivered in order
    worst, j = 0, 0
    for now in range(0, t_end, 2_000_000):
        while j < capture.size and arrive[j] <= now:
            ft.write(int(capture[j]), np.zeros(6, np.float32))
            j += 1
        if j:
            worst = max(worst, now - int(capture[j - 1]))
        assert dog.check_streams(now) is None, (now, dog.trip)
    assert worst > 14_000_000  # the stalls did happen: older than the old 12 ms limit


def test_a_stream_that_stops_trips_within_its_limit() -> None:
    dog, ft = _fast_reader_dog()
    check = 2_000_000  # WatchdogConfig.check_hz = 500
    for t in range(0, 1_000_000_000, 4_000_000):
        ft.write(t, np.zeros(6, np.float32))
        assert dog.check_streams(t) is None
    last = 996_000_000
    limit = dog.stale_limit_ns("force_torque")
    now = last
    while dog.check_streams(now) is None:
        now += check
    assert limit < now - last <= limit + check
    assert "40.00 ms" in dog.trip.detail and "'fast' stage" in dog.trip.detail
