"""Runtime benchmark: the multi-rate runtime vs a synchronous loop, same policy, one run.

    python benchmarks/runtime.py --json out.json [--duration 10]

Same as ``mrest bench runtime``; the logic lives in :mod:`mrest.runtime.bench` (its command
line in :mod:`mrest.runtime.commands.bench`) so the installed console script works without this
checkout. Prints JSON with ``fast_hz``, ``mid_hz``,
``slow_hz``, ``fast_lateness_ms`` {p50, p99, max}, ``sync_hz``, ``ratio`` and the model sizes.
"""

from __future__ import annotations

import sys

from mrest.runtime.commands.bench import main

if __name__ == "__main__":
    sys.exit(main())
