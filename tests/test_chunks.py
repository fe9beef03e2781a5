"""Action chunks: one blending rule (mrest.chunks) for validation, evaluation and the runtime."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mrest.chunks import ChunkBlend

STEP = 10


@dataclass
class Out:
    tick_ns: int
    value: np.ndarray


def _chunk(start: float, h: int = 4, grip: float = -1.0) -> np.ndarray:
    """(1, h, 2): motion start, start+1, ... and a constant gripper."""
    return np.stack([np.arange(h) + start, np.full(h, grip)], axis=1)[None].astype(np.float32)


def test_one_chunk_gives_its_entry_for_the_control_time():
    b = ChunkBlend(4, STEP, decay=0.0)
    outs = [Out(100, _chunk(0.0))]
    assert [b.blend(outs, t)[0] for t in (100, 110, 120, 130)] == [0.0, 1.0, 2.0, 3.0]


def test_overlapping_chunks_are_averaged_with_acts_weights_oldest_first():
    b = ChunkBlend(4, STEP, decay=0.5)
    # at t=120 the chunk ticked at 100 offers entry 2 (value 2), the one at 120 entry 0 (10)
    outs = [Out(100, _chunk(0.0)), Out(120, _chunk(10.0))]
    w = np.exp(-0.5 * np.arange(2))
    assert b.blend(outs, 120)[0] == pytest.approx((2 * w[0] + 10 * w[1]) / w.sum(), rel=1e-6)
    # at t=140 the old chunk no longer covers the time: only the newer one counts
    assert b.blend(outs, 140)[0] == pytest.approx(12.0)


def test_expired_chunks_hold_the_newest_last_action_and_nothing_gives_none():
    b = ChunkBlend(4, STEP)
    assert b.blend([Out(0, _chunk(0.0)), Out(10, _chunk(5.0))], 500)[0] == pytest.approx(8.0)
    assert b.blend([], 0) is None


def test_a_discrete_gripper_is_snapped_not_averaged():
    b = ChunkBlend(4, STEP, decay=0.0, discrete=((1, -1.0, 1.0),))
    outs = [Out(0, _chunk(0.0, grip=-1.0)), Out(10, _chunk(0.0, grip=1.0)),
            Out(20, _chunk(0.0, grip=1.0))]
    assert b.blend(outs, 20)[1] == 1.0
    assert b.blend(outs[:2], 10)[1] in (-1.0, 1.0)


@pytest.mark.parametrize("kw", [{"horizon": 0, "step_ns": 1}, {"horizon": 2, "step_ns": 0},
                                {"horizon": 2, "step_ns": 1, "decay": float("nan")}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        ChunkBlend(**kw)


def test_a_negative_decay_favours_the_newest_chunk_without_overflow():
    b = ChunkBlend(4, STEP, decay=-2.0)
    outs = [Out(100, _chunk(0.0)), Out(120, _chunk(10.0))]
    w = np.exp(2.0 * np.arange(2))
    assert b.blend(outs, 120)[0] == pytest.approx((2 * w[0] + 10 * w[1]) / w.sum(), rel=1e-6)
    many = ChunkBlend(400, STEP, decay=-5.0)  # exp(5 * 399) alone would overflow
    outs = [Out(i * STEP, _chunk(float(i), h=400)) for i in range(400)]
    got = many.blend(outs, 399 * STEP)
    assert np.isfinite(got).all() and got[0] == pytest.approx(399.0)


def test_set_chunk_decay_reblends_a_chunking_policy_and_refuses_a_single_step_one(
        tiny_chunked_run, tiny_trained_run):
    from mrest.checkpoints.store import load_policy
    from mrest.chunks import set_chunk_decay
    from mrest.errors import ConfigError

    chunked = load_policy(tiny_chunked_run[0])
    assert chunked.chunk_blend.decay == pytest.approx(0.01)  # the config's
    set_chunk_decay(chunked, -0.5)
    assert chunked.chunk_blend.decay == -0.5 and chunked.chunk_blend.horizon == 4
    with pytest.raises(ValueError, match="finite"):
        set_chunk_decay(chunked, float("inf"))
    with pytest.raises(ConfigError, match="one action per tick"):
        set_chunk_decay(load_policy(tiny_trained_run[0]), 0.3)
