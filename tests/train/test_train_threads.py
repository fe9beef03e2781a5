"""train.num_threads=0: the intra-op thread count follows the idle cores (mrest.train.threads)."""

import torch

from mrest.configs import apply_overrides, preset
from mrest.train.threads import AdaptiveThreads, idle_cores


def test_idle_cores_leaves_out_this_process_and_stays_in_range():
    assert idle_cores(load=0.1, own=0, cpus=2) == 2
    assert idle_cores(load=2.0, own=2, cpus=2) == 2  # the load is our own two threads
    assert idle_cores(load=3.0, own=2, cpus=2) == 1  # another job holds a core
    assert idle_cores(load=9.0, own=1, cpus=2) == 1  # never below one
    assert idle_cores(load=0.0, own=0, cpus=16) == 16


def test_adaptive_threads_rechecks_after_the_interval_only():
    before = torch.get_num_threads()
    now, load = [0.0], [0.2]
    th = AdaptiveThreads(interval_s=30.0, cpus=2, loadavg=lambda: (load[0], 0.0, 0.0),
                         clock=lambda: now[0])
    try:
        assert th.update() == 2 and torch.get_num_threads() == 2
        load[0] = 3.5  # another job arrives: two of ours plus 1.5 of theirs
        now[0] = 10.0
        assert th.update() == 2  # not re-checked yet
        now[0] = 31.0
        assert th.update() == 1 and torch.get_num_threads() == 1
        load[0] = 1.0  # it left; the load is our one thread
        now[0] = 62.0
        assert th.update() == 2
        assert th.changes == [2, 1, 2]
    finally:
        torch.set_num_threads(before)


def test_zero_threads_is_a_valid_override_and_negative_is_not():
    import pytest

    cfg = apply_overrides(preset("cpu"), ["train.num_threads=0"]).validate()
    assert cfg.train.num_threads == 0
    with pytest.raises(ValueError, match="num_threads"):
        apply_overrides(preset("cpu"), ["train.num_threads=-1"]).validate()
