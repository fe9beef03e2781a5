"""run_ordered_local: results in item order, serially or from a spawned pool, init once."""

import os

from mrest.distributed.local_backend import run_ordered_local

_STATE: dict = {}


def _init(tag: str) -> None:
    _STATE["tag"], _STATE["inits"] = tag, _STATE.get("inits", 0) + 1


def _run(x: int) -> tuple[int, str, int, int]:
    return x * x, _STATE["tag"], _STATE["inits"], os.getpid()


def _close() -> None:
    _STATE["closed"] = True


def test_serial_runs_here_with_the_serial_init_args_and_closes():
    _STATE.clear()
    out = list(run_ordered_local(_run, range(5), workers=1, init=_init, init_args=("pool",),
                                 close=_close, serial_init_args=("serial",)))
    assert [o[0] for o in out] == [0, 1, 4, 9, 16]
    assert {o[1] for o in out} == {"serial"} and {o[3] for o in out} == {os.getpid()}
    assert _STATE["inits"] == 1 and _STATE["closed"]


def test_a_pool_keeps_item_order_and_inits_each_worker_once():
    out = list(run_ordered_local(_run, iter(range(12)), workers=2, init=_init,
                                 init_args=("pool",)))
    assert [o[0] for o in out] == [x * x for x in range(12)]
    assert {o[1] for o in out} == {"pool"} and os.getpid() not in {o[3] for o in out}
    assert {o[2] for o in out} == {1}  # the state was built once per process


def test_stopping_early_takes_only_what_was_submitted_from_an_endless_iterator():
    import itertools

    gen = run_ordered_local(_run, itertools.count(), workers=2, init=_init, init_args=("p",))
    first = [next(gen)[0] for _ in range(3)]
    gen.close()
    assert first == [0, 1, 4]
