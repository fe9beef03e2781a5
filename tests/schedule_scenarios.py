"""Hypothesis strategies of random multi-rate scenarios (stages, jittered stream times), shared
by the schedule rule's property tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from mrest.streams import NS_PER_S, StageSpec


@st.composite
def jittered_stream(draw, rate_hz: float, t_end_ns: int) -> np.ndarray:
    """Capture times near k / rate with jitter, dropped frames and a possibly late start."""
    period = NS_PER_S / rate_hz
    n = int(t_end_ns / period) + 1
    jitter = draw(st.floats(0.0, 0.45))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    t = np.arange(n) * period + rng.uniform(-jitter, jitter, n) * period
    t = np.maximum(t, 0).astype(np.int64)
    keep = rng.uniform(size=n) >= draw(st.floats(0.0, 0.5))  # dropped frames
    start = draw(st.integers(0, t_end_ns // 3))  # sensor comes up late: first ticks missing
    t = np.sort(t[keep & (t >= start)])
    return t


@st.composite
def scenario(draw):
    t_end_ns = draw(st.integers(10**8, 2 * NS_PER_S))
    cam_rate = draw(st.sampled_from([30.0, 29.97, 15.0, 60.0]))
    ft_rate = draw(st.sampled_from([250.0, 200.0, 333.0]))
    slow = draw(st.sampled_from([5.0, 3.0, 7.5]))
    mid = draw(st.sampled_from([20.0, 15.0, 30.0]))
    fast = draw(st.sampled_from([75.0, 100.0, 200.0, 60.0]))
    lat = [draw(st.sampled_from([0.0, 0.0, 0.013, 0.1, 0.2])) for _ in range(3)]
    ft_window = draw(st.sampled_from([1, 1, 4]))
    stages = (
        StageSpec("slow", slow, ("third",), latency_s=lat[0]),
        StageSpec("mid", mid, ("wrist",), ("slow",), latency_s=lat[1]),
        StageSpec("fast", fast, ("ft",), ("mid",), latency_s=lat[2], history={"ft": ft_window}),
    )
    times = {
        "third": draw(jittered_stream(cam_rate, t_end_ns)),
        "wrist": draw(jittered_stream(cam_rate, t_end_ns)),
        "ft": draw(jittered_stream(ft_rate, t_end_ns)),
    }
    return stages, times, t_end_ns
