"""kill -9 of a writer loses at most the episode in progress; committed episodes stay intact."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from mrest.data import layout
from mrest.data.store import Dataset, DatasetWriter

# Shared by the child writer and the checks below, so both produce the same bytes.
DATA_SOURCE = textwrap.dedent("""
    import numpy as np
    from mrest.streams import StreamKind, StreamSpec

    SPECS = [
        StreamSpec("cam", StreamKind.RGB, (16, 16, 3), "uint8", 30.0),
        StreamSpec("ft", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0),
    ]

    def episode_data(seed, n_cam=40, n_ft=1500):
        rng = np.random.default_rng(seed)
        return {
            "cam": (np.arange(n_cam, dtype=np.int64) * 33_333_333,
                    rng.integers(0, 256, (n_cam, 16, 16, 3), dtype=np.uint8)),
            "ft": (np.arange(n_ft, dtype=np.int64) * 4_000_000,
                   rng.normal(size=(n_ft, 6)).astype(np.float32)),
        }

    def write_episode(w, seed):
        with w.episode(f"episode seed {seed}", split="train", task="t", meta={"seed": seed}) as ep:
            for name, (t, x) in episode_data(seed).items():
                ep.add_many(name, t, x)
""")

CHILD = DATA_SOURCE + textwrap.dedent("""
    import sys, time
    from mrest.data.store import DatasetWriter

    path, mode, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    w = DatasetWriter.open_or_create(path, SPECS, suite={"name": "sigkill"})
    if mode == "block":
        for seed in range(n):
            write_episode(w, seed)
        ep = w.episode("never committed", split="train", task="t")
        t, x = episode_data(999)["ft"]
        ep.add_many("ft", t, x)          # > one chunk: flushed to disk before the kill
        t, x = episode_data(999)["cam"]
        for i in range(len(t)):
            ep.add("cam", int(t[i]), x[i])
        print("READY", flush=True)
        time.sleep(600)
    else:  # "loop": keep committing until killed at an arbitrary moment
        seed = n
        while True:
            write_episode(w, seed)
            print(seed, flush=True)
            seed += 1
""")

ns: dict = {}
exec(DATA_SOURCE, ns)  # noqa: S102 -- our own constant source, shared with the child


def _start_child(tmp_path: Path, ds: Path, mode: str, n: int) -> subprocess.Popen:
    script = tmp_path / "writer.py"
    script.write_text(CHILD)
    return subprocess.Popen([sys.executable, str(script), str(ds), mode, str(n)],
                            stdout=subprocess.PIPE, text=True)


def _assert_episodes_intact(ds: Dataset, seeds: list[int]) -> None:
    assert [e.meta["seed"] for e in ds.episodes] == seeds
    for ep, seed in enumerate(seeds):
        for name, (t, x) in ns["episode_data"](seed).items():
            np.testing.assert_array_equal(ds.times(ep, name), t)
            assert ds.read(ep, name).tobytes() == x.tobytes()


def test_sigkill_mid_episode_keeps_committed_and_drops_partial(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    child = _start_child(tmp_path, path, "block", 3)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "READY"
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    # The killed episode's first ft chunk (1500 samples = 2 chunks per episode) is on disk ...
    partial_chunk = layout.chunk_file(layout.stream_dir(path, "ft") / "data", 6, 2)
    assert partial_chunk.exists()

    ds = Dataset.open(path)  # full validation: every chunk and checksum
    _assert_episodes_intact(ds, [0, 1, 2])

    # ... and appending continues after them, trimming the partial episode's leftovers.
    with DatasetWriter.open_append(path, ns["SPECS"]) as w:
        assert w.num_episodes == 3
        assert not partial_chunk.exists()
        ns["write_episode"](w, 3)
    _assert_episodes_intact(Dataset.open(path), [0, 1, 2, 3])


def test_sigkill_at_arbitrary_moments_never_breaks_committed(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    rng = np.random.default_rng(0)
    committed: list[int] = []
    for _round in range(3):
        child = _start_child(tmp_path, path, "loop", len(committed))
        assert child.stdout is not None
        first = child.stdout.readline()  # at least one episode per round
        assert first.strip()
        time.sleep(float(rng.uniform(0.0, 0.4)))
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
        ds = Dataset.open(path)
        seeds = [e.meta["seed"] for e in ds.episodes]
        assert seeds == list(range(len(seeds))) and len(seeds) > len(committed)
        _assert_episodes_intact(ds, seeds)
        committed = seeds
