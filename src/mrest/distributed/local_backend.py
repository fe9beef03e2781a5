"""Items run in this process or a local pool of spawned processes, results in item order.

The local counterpart of :func:`mrest.distributed.ray_backend.run_ordered`, shared by
``mrest collect`` and ``mrest dagger`` (``--backend local``):

    for result in run_ordered_local(run_one, items, workers=2, init=init_worker,
                                    init_args=(spec,), close=close_worker):
        ...  # one result per item, in the order of ``items``

With ``workers <= 1`` everything runs here: ``init(*serial_init_args)`` (default: ``init_args``)
once, then each item, then ``close()``. Otherwise each of ``workers`` spawned processes (fresh
OpenGL contexts: no forked MuJoCo or GL state) runs ``init(*init_args)`` once; at most
``2 * workers`` items are submitted ahead of the one being yielded, so a caller that stops early
(enough episodes written) leaves little work behind and items may be an unbounded iterator.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any


def run_ordered_local(fn: Callable[[Any], Any], items: Iterable[Any], *, workers: int,
                      init: Callable[..., None] | None = None, init_args: Sequence[Any] = (),
                      close: Callable[[], None] | None = None,
                      serial_init_args: Sequence[Any] | None = None) -> Iterator[Any]:
    """Yield ``fn(item)`` for every item, in the order of ``items`` (see the module doc).
    ``fn`` and ``init`` must be importable module-level functions for ``workers > 1``."""
    if workers <= 1:
        if init is not None:
            init(*(init_args if serial_init_args is None else serial_init_args))
        try:
            for item in items:
                yield fn(item)
        finally:
            if close is not None:
                close()
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, init, tuple(init_args)) as pool:
        pending: collections.deque = collections.deque()
        for item in items:
            pending.append(pool.apply_async(fn, (item,)))
            if len(pending) >= 2 * workers:
                yield pending.popleft().get()
        while pending:
            yield pending.popleft().get()
