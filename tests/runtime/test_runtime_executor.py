"""The threaded executor on the wall clock: short runs, loose timing bounds, real faults."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch
from staged_convnet import StagedConvNet, coarse_like_streams

from mrest.runtime.executor import Executor, ExecutorConfig
from mrest.runtime.robots.replay import ReplayRobot
from mrest.runtime.watchdog import WatchdogConfig

torch.set_num_threads(1)
SPECS = coarse_like_streams()


def make_robot() -> ReplayRobot:
    rng = np.random.default_rng(0)
    frames = {
        s: (rng.integers(0, 256, (8, *spec.shape), dtype=np.uint8) if spec.dtype == "uint8"
            else rng.standard_normal((50, *spec.shape)).astype(np.float32))
        for s, spec in SPECS.items()
    }
    return ReplayRobot.periodic(SPECS, frames)


# Other jobs share this 2-core box, so publishing threads may fall behind by tens of ms: the
# tests use generous limits (the exact 3-period rule is tested on the virtual clock).
LENIENT = WatchdogConfig(startup_grace_s=0.2, stale_periods=100, max_consecutive_misses=10**6)
STALE_TEST = WatchdogConfig(startup_grace_s=0.2, stale_periods=25, max_consecutive_misses=10**6)


def run_with(policy, robot, seconds: float, at: float | None = None, fault=None,
             watchdog: WatchdogConfig = LENIENT, **cfg):
    config = ExecutorConfig(watchdog=watchdog, **cfg)
    ex = Executor(policy, robot, config)
    if fault is not None:
        threading.Thread(target=_fault_once_running, args=(ex, at, fault), daemon=True).start()
    return ex.run(seconds), ex


def _fault_once_running(ex, at: float, fault) -> None:
    """Apply ``fault`` ``at`` seconds after the first force-torque sample arrived: a timer from
    the call itself fired during a slow warm-up on a loaded box, before any sample existed."""
    deadline = time.monotonic() + 120
    while ex.stepper.streams["force_torque"].latest_time_ns() is None and \
            time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(at)
    fault()


def test_runs_every_stage_near_its_rate_and_sends_clipped_actions() -> None:
    robot = make_robot()
    res, _ = run_with(StagedConvNet(), robot, 1.5)
    assert res.trip is None, res.trip
    s = res.summary()["stages"]
    for name, hz in (("slow", 5), ("mid", 20), ("fast", 75)):
        assert s[name]["achieved_hz"] > 0.25 * hz, (name, s[name])
    assert len(robot.commands) == s["fast"]["ticks"]
    steps = np.diff([c.target for c in robot.commands], axis=0)
    assert (np.linalg.norm(steps, axis=1) <= robot.limits.max_speed_m_s / 75 + 1e-9).all()
    st = res.summary()["action_staleness_ms"]
    assert set(st) == set(SPECS) and st["third_person_rgb"]["p50"] > st["force_torque"]["p50"]


class RaisingPolicy(StagedConvNet):
    def __init__(self, fail_after_s: float):
        super().__init__()
        self.fail_at = time.monotonic() + fail_after_s

    def stage_forward(self, stage, inputs):
        if stage == "mid" and time.monotonic() > self.fail_at:
            raise RuntimeError("wrist camera decoder exploded")
        return super().stage_forward(stage, inputs)


def test_a_stage_that_raises_trips_and_the_robot_holds() -> None:
    robot = make_robot()
    res, _ = run_with(RaisingPolicy(0.4), robot, 3.0)
    assert res.trip is not None and res.trip.cause == "stage_error"
    assert res.trip.source == "mid" and "exploded" in res.trip.detail
    assert robot.held and res.duration_s < 2.0  # the run ended at the trip, not at 3 s
    after = [c for c in robot.commands if c.t_ns > res.trip.t_ns]
    assert all(np.array_equal(c.target, robot.commands[-1].target) for c in after)


def test_a_stream_that_stops_trips_within_its_limit() -> None:
    robot = make_robot()
    res, ex = run_with(StagedConvNet(), robot, 3.0, at=0.5,
                       fault=lambda: robot.silenced.add("force_torque"), watchdog=STALE_TEST)
    assert res.trip is not None and (res.trip.cause, res.trip.source) == \
        ("stale_stream", "force_torque")
    last = ex.stepper.streams["force_torque"].latest_time_ns()
    limit = ex.watchdog.stale_limit_ns("force_torque")  # 25 periods = 100 ms
    late = res.trip.t_ns - last
    # Never early; detection latency is the check period plus scheduling noise on a busy box.
    assert limit < late < limit + 150_000_000, late
    assert robot.held


def test_nan_force_torque_samples_are_rejected_and_never_reach_the_policy() -> None:
    seen: list[bool] = []

    class Checking(StagedConvNet):
        def stage_forward(self, stage, inputs):
            if stage == "fast":
                seen.append(bool(torch.isfinite(inputs.streams["force_torque"]).all()))
            return super().stage_forward(stage, inputs)

    robot = make_robot()
    res, _ = run_with(Checking(), robot, 2.0, at=0.4,
                      fault=lambda: robot.corrupt.update(
                          force_torque=np.full(6, np.nan, np.float32)))
    assert res.rejected_nonfinite["force_torque"] > 0
    assert seen and all(seen)
    assert res.trip is not None and res.trip.source == "force_torque"


@pytest.mark.parametrize("stage", ["fast"])
def test_rate_override_and_unknown_stage(stage) -> None:
    with pytest.raises(ValueError, match="unknown stages"):
        Executor(StagedConvNet(), make_robot(), ExecutorConfig(rates_hz={"nope": 1.0}))
    ex = Executor(StagedConvNet(), make_robot(), ExecutorConfig(rates_hz={stage: 200.0}))
    assert ex.stages[-1].rate_hz == 200.0


def test_background_threads_can_be_deprioritised() -> None:
    import os

    from mrest.runtime.scheduling import lower_thread_priority

    seen: list[int] = []

    def body() -> None:
        before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        lower_thread_priority(3)
        seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) - before)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [min(3, 19 - os.getpriority(os.PRIO_PROCESS, 0))]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == \
        os.getpriority(os.PRIO_PROCESS, 0)  # the calling thread is untouched


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "interrupt"])
def test_a_signal_or_interrupt_mid_run_stops_it_and_the_robot_holds(how) -> None:
    """Ctrl-C and SIGTERM reach the run as a stop request, never as an exception inside its
    wait (that once ended a run in RuntimeError: 'release unlocked lock'), and the run names
    the signal; the handlers are put back."""
    import os
    import signal

    # a shell without job control starts jobs with SIGINT ignored, and a run leaves an ignored
    # signal alone: give this process the defaults of a terminal for the test
    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    before = {sig: signal.signal(sig, default) for sig, default in defaults.items()}
    try:
        robot = make_robot()
        ex_box: list[Executor] = []
        handlers_while_running: list[dict] = []

        def fault() -> None:
            handlers_while_running.append({sig: signal.getsignal(sig) for sig in defaults})
            if how == "interrupt":
                ex_box[0].interrupt()
            else:
                os.kill(os.getpid(), getattr(signal, how))

        ex = Executor(StagedConvNet(), robot, ExecutorConfig(watchdog=LENIENT))
        ex_box.append(ex)
        threading.Thread(target=_fault_once_running, args=(ex, 0.3, fault), daemon=True).start()
        res = ex.run(30.0)
        assert res.interrupted and res.trip is None
        assert robot.held and res.duration_s < 10.0
        assert ex.stop_signal == (None if how == "interrupt" else getattr(signal, how))
        # the run's own handlers, not KeyboardInterrupt or the default, took the signals
        assert handlers_while_running
        assert all(handlers_while_running[0][sig] is not d for sig, d in defaults.items())
        assert all(signal.getsignal(sig) is d for sig, d in defaults.items())
    finally:
        for sig, old in before.items():
            signal.signal(sig, old)
