"""How promptly the simulated robot's samples reach the runtime, and how still the host holds.

    python benchmarks/sim_robot_timing.py [--duration 20]

Two measurements, side by side in one run:

* ``host``: a wake-up probe -- a thread at SCHED_FIFO 90 (the highest priority anything here
  asks for; normal scheduling where refused) sleeps 1 ms in a loop and records how late each
  wake-up is, once on a quiet machine and once with one pure-Python busy process beside it.
  Nothing in user space can beat this: it is the floor the operating system and the hypervisor
  set for every real-time thread.
* ``sim``: :class:`~mrest.runtime.robots.sim.SimRobot` alone (no policy), a zero action at
  75 Hz, for each variant of its timing settings: the delivery delay of every force-torque
  sample (capture to arrival in this process) and the longest gap between arrivals. The
  watchdog's default limit for force-torque (250 Hz) is 3 periods = 12 ms of sample age.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import threading
import time

import numpy as np

from mrest.runtime.clock import WallClock
from mrest.runtime.robots.sim import SimRobot, SimRobotConfig
from mrest.runtime.scheduling import realtime_thread

VARIANTS = {
    "normal priority (as before)": {"rt_priority": 0},
    "current default (SCHED_FIFO 20)": {},
    "1 ms slices, SCHED_FIFO 20": {"step_hz": 1000.0},
}


def _busy(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


def wakeup_probe(duration_s: float, busy: bool) -> dict[str, float | int | bool]:
    """Lateness of 1 ms sleeps of a SCHED_FIFO 90 thread, optionally beside a busy process."""
    proc = None
    if busy:
        proc = mp.get_context("spawn").Process(target=_busy, args=(time.monotonic() + duration_s,))
        proc.start()
    result: dict[str, float | int | bool] = {}

    def probe() -> None:
        result["fifo"] = realtime_thread(90)
        late = []
        prev = time.monotonic_ns()
        end = prev + int(duration_s * 1e9)
        while prev < end:
            time.sleep(0.001)
            now = time.monotonic_ns()
            late.append(now - prev - 1_000_000)
            prev = now
        a = np.asarray(late, np.float64) / 1e6
        result.update(p99_ms=float(np.percentile(a, 99)), p999_ms=float(np.percentile(a, 99.9)),
                      max_ms=float(a.max()), over_5ms=int((a > 5).sum()), wakeups=int(a.size))

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    if proc is not None:
        proc.join()
    return result


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far (Linux ``/proc``), else None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sim_delivery(duration_s: float, overrides: dict) -> dict:
    robot = SimRobot("small", SimRobotConfig(max_duration_s=duration_s + 5.0, **overrides))
    arrivals: list[int] = []
    captures: list[int] = []
    clock = WallClock()

    def sink(name: str, t_ns: int, sample: np.ndarray) -> None:
        if name == "force_torque":
            arrivals.append(clock.now_ns())
            captures.append(t_ns)

    robot.prepare()
    robot.start(clock, sink)
    cpu0 = process_cpu_s(robot._proc.pid)  # the scene build is not part of the run
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        robot.apply_action(np.zeros(4, np.float32), clock.now_ns())
        time.sleep(1 / 75)
    cpu_s = process_cpu_s(robot._proc.pid)
    robot.stop()
    d = robot.describe()
    if len(arrivals) < 2:
        raise SystemExit(f"the simulated robot delivered {len(arrivals)} force-torque samples "
                         f"in {duration_s} s; errors: {robot.errors()}")
    gaps = np.diff(np.asarray(arrivals, np.float64)) / 1e6
    delay = (np.asarray(arrivals) - np.asarray(captures)) / 1e6
    return {"settings": {k: d[k] for k in ("step_hz", "rt_priority", "rt_priority_applied")},
            "slices": d["slices"], "late_slices": d["late_slices"],
            "simulation_cpu_share": None if cpu_s is None or cpu0 is None
            else (cpu_s - cpu0) / duration_s,
            "force_torque_delivery_ms": d["delivery_ms"].get("force_torque"),
            "force_torque_arrival_gap_ms": {
                "p99": float(np.percentile(gaps, 99)), "max": float(gaps.max()),
                "over_8ms": int((gaps > 8).sum())},
            "worst_delivery_at_s": float(captures[int(delay.argmax())] / 1e9)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per measurement")
    p.add_argument("--repeats", type=int, default=1,
                   help="rounds of the sim variants, interleaved (each variant a list)")
    p.add_argument("--no-host", action="store_true", help="skip the host wake-up probe")
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    out: dict = {"machine": {"cpus": os.cpu_count(), "load_avg": os.getloadavg()},
                 "duration_s": args.duration}
    if not args.no_host:
        out["host"] = {"quiet": wakeup_probe(args.duration, busy=False),
                       "one_core_busy": wakeup_probe(args.duration, busy=True)}
    sim: dict[str, list] = {name: [] for name in VARIANTS}
    for _ in range(args.repeats):
        for name, ov in VARIANTS.items():
            sim[name].append(sim_delivery(args.duration, ov))
    out["sim"] = sim
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
