"""Scheduling helpers: the frozen heap keeps old objects out of collections, and lets go."""

from __future__ import annotations

import gc

from mrest.runtime.scheduling import frozen_heap


def test_frozen_heap_freezes_then_unfreezes() -> None:
    before = gc.get_freeze_count()
    old = [[i] for i in range(1000)]  # noqa: F841 -- exists before the frozen section
    with frozen_heap():
        assert gc.get_freeze_count() >= before + 1000
        young = []
        young.append(young)  # a cycle made inside is still collected
        del young
        assert gc.collect() >= 1
    assert gc.get_freeze_count() == 0

