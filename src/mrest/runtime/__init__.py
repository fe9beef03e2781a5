"""mrest.runtime: run a staged policy in real time, each stage at its own rate.

Layers (each usable alone):

* :mod:`~mrest.runtime.clock` -- ``WallClock`` and ``VirtualClock`` (int64 ns from run start).
* :mod:`~mrest.runtime.buffers` -- lock-free time-stamped ring buffers, one writer many readers:
  ``StreamBuffer`` per sensor (rejects and counts non-finite samples), ``StageOutputBuffer``
  per stage output (looked up by availability time).
* :mod:`~mrest.runtime.stepper` -- the clock-agnostic core: ``PolicyStepper.run_tick`` applies
  the schedule rule of :mod:`mrest.schedule` to one tick, and ``VirtualClockRunner`` drives it
  deterministically on a virtual clock (the API simulated evaluation uses).
* :mod:`~mrest.runtime.executor` -- ``Executor``: one thread per stage on the wall clock, a
  watchdog thread, actions to a robot; :mod:`~mrest.runtime.watchdog`,
  :mod:`~mrest.runtime.metrics`, :mod:`~mrest.runtime.plot`.
* :mod:`~mrest.runtime.robots` -- the ``Robot`` interface, ``SimRobot`` (MT-Coarse in real
  time) and ``ReplayRobot`` (recorded samples, open loop).

Heavy modules (torch, mujoco) are imported by the submodules, not here.
"""
