"""train.num_threads=0: the intra-op thread count follows the idle cores (mrest.train.threads)."""

import pytest
import torch

from mrest.configs import apply_overrides, preset
from mrest.train.threads import AdaptiveThreads, idle_cores, machine_busy_s, sample_cpu


@pytest.fixture
def keep_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_idle_cores_rounds_and_stays_in_range():
    assert idle_cores(0.1, cpus=2) == 2
    assert idle_cores(0.6, cpus=2) == 1
    assert idle_cores(9.0, cpus=2) == 1  # never below one
    assert idle_cores(-0.3, cpus=16) == 16


class FakeMachine:
    """A 2-core machine whose other processes use ``others`` cores; this process uses
    ``mine`` cores; time moves only when told."""

    def __init__(self):
        self.t, self.busy, self.own, self.others, self.mine = 0.0, 0.0, 0.0, 0.0, 1.0

    def advance(self, dt: float) -> None:
        self.t += dt
        self.busy += (self.others + self.mine) * dt
        self.own += self.mine * dt

    def sample(self):
        return self.t, self.busy, self.own


def test_adaptive_threads_follows_other_processes_and_rechecks_after_the_interval(
        keep_threads):
    m = FakeMachine()
    th = AdaptiveThreads(interval_s=30.0, cpus=2, sample=m.sample, clock=lambda: m.t,
                         sleep=m.advance)
    assert th.update() == 2 and torch.get_num_threads() == 2  # idle box
    m.mine = 2.0
    m.others = 1.0  # another job arrives
    m.advance(10.0)
    assert th.update() == 2  # not re-checked yet
    m.advance(21.0)
    assert th.update() == 1 and torch.get_num_threads() == 1
    m.mine, m.others = 1.0, 0.0  # it left
    m.advance(31.0)
    assert th.update() == 2
    assert th.changes == [2, 1, 2]
    torch.set_num_threads(3)
    th2 = AdaptiveThreads(cpus=2, sample=m.sample, clock=lambda: m.t, sleep=m.advance)
    th2.update()
    th2.restore()
    assert torch.get_num_threads() == 3


def test_without_proc_stat_the_load_average_less_our_threads_decides(keep_threads):
    load = [0.2]
    th = AdaptiveThreads(interval_s=0.0, cpus=2, sample=lambda: None,
                         loadavg=lambda: (load[0], 0.0, 0.0))
    assert th.update() == 2
    load[0] = 2.1  # our two threads
    assert th.update() == 2
    load[0] = 3.2  # and someone else's
    assert th.update() == 1


def test_this_machine_reports_busy_time():
    busy = machine_busy_s()
    if busy is None:
        pytest.skip("no /proc/stat here")
    assert busy > 0 and sample_cpu()[1] >= busy


def test_zero_threads_is_a_valid_override_and_negative_is_not():
    cfg = apply_overrides(preset("cpu"), ["train.num_threads=0"]).validate()
    assert cfg.train.num_threads == 0
    with pytest.raises(ValueError, match="num_threads"):
        apply_overrides(preset("cpu"), ["train.num_threads=-1"]).validate()
