"""Ring buffers: the rule's lookup, windows, wrap-around, rejection of bad samples, concurrency."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mrest.runtime.buffers import BufferOverrun, StageOutput, StageOutputBuffer, StreamBuffer
from mrest.schedule import latest_at_or_before
from mrest.streams import StreamKind, StreamSpec

FT = StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0)


def test_lookup_matches_the_rule_across_wraparound() -> None:
    buf = StreamBuffer(FT, capacity=10)
    times = np.cumsum(np.random.default_rng(0).integers(1, 5, size=40)) * 1000
    for i, t in enumerate(times):
        assert buf.write(int(t), np.full(6, i, np.float32)) == i
    for q in range(int(times[-7]), int(times[-1]) + 3000, 500):
        want = int(latest_at_or_before(times, q))
        assert buf.latest_index_at_or_before(q) == want
        w = buf.read_window(q, window=3)
        assert w.idx == (want - 2, want - 1, want)
        assert w.data[:, 0].tolist() == [want - 2, want - 1, want]
        assert w.capture_ns[-1] == times[want]


def test_missing_before_first_sample_and_overrun_after_wrap() -> None:
    buf = StreamBuffer(FT, capacity=4)
    w = buf.read_window(100, window=2)
    assert w.idx == (-1, -1) and not w.data.any()
    buf.write(200, np.ones(6, np.float32))
    w = buf.read_window(250, window=2)
    assert w.idx == (-1, 0) and w.data[0].sum() == 0 and w.data[1].sum() == 6
    for t in range(300, 1000, 100):
        buf.write(t, np.ones(6, np.float32))
    with pytest.raises(BufferOverrun):
        buf.read_window(250)  # that sample was overwritten: say so, never return a wrong one


def test_non_finite_and_out_of_order_samples_are_rejected_and_counted() -> None:
    buf = StreamBuffer(FT, capacity=8)
    assert buf.write(10, np.zeros(6, np.float32)) == 0
    bad = np.zeros(6, np.float32)
    bad[3] = np.nan
    assert buf.write(20, bad) is None
    assert buf.write(30, np.full(6, np.inf, np.float32)) is None
    assert buf.write(5, np.zeros(6, np.float32)) is None
    assert (buf.rejected_nonfinite, buf.rejected_out_of_order, len(buf)) == (2, 1, 1)
    assert buf.latest_index_at_or_before(25) == 0
    with pytest.raises(ValueError, match="shape"):
        buf.write(40, np.zeros(5, np.float32))


def test_stage_outputs_are_found_by_availability_time() -> None:
    buf = StageOutputBuffer("slow", capacity=4)
    assert buf.latest_available_at(0) is None
    for k in range(6):
        buf.publish(StageOutput(k, k * 100, k * 100 + 150, f"out{k}", {}))
    out = buf.latest_available_at(560)
    assert out is not None and out.k == 4  # tick 4 at 400 is available from 550
    with pytest.raises(ValueError):
        buf.publish(StageOutput(6, 600, 600, "x", {}))  # availability went backwards


def test_one_writer_many_readers_never_see_torn_or_misattributed_samples() -> None:
    spec = StreamSpec("cam", StreamKind.RGB, (64, 64, 3), "uint8", 1000.0)
    buf = StreamBuffer(spec, capacity=6)
    stop = threading.Event()
    errors: list[str] = []

    def writer() -> None:
        for i in range(3000):
            buf.write(i * 10, np.full((64, 64, 3), i % 251, np.uint8))
        stop.set()

    def reader() -> None:
        while not stop.is_set():
            n = len(buf)
            if n < 2:
                continue
            try:
                w = buf.read_window((n - 1) * 10, window=2)
            except BufferOverrun:
                continue
            for idx, img in zip(w.idx, w.data, strict=True):
                if idx >= 0 and not (img == idx % 251).all():
                    errors.append(f"sample {idx} torn or wrong")

    threads = [threading.Thread(target=writer)] + [threading.Thread(target=reader)
                                                   for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:3]
