"""Cells of an experiment and their records on disk: what was planned, which steps are done.

A cell is one (variant, suite, training seed); its directory ``OUT/cells/VARIANT/SUITE/seedK``
holds::

    cell.json     the plan: data (path, size), the overrides and the full resolved config,
                  the evaluation settings, the code revision that planned it
    state.json    the steps done, each with its wall time and inputs' hash: "data", "train"
                  (checkpoint, steps, epochs), "train_progress" (while training), and
                  "eval/SPLIT" (eval.json, successes, episodes); "done" once all are
    run/          the training run (resumable from its last checkpoint)
    eval/SPLIT/   eval.json and eval.md of each split
    log.txt       the cell's output when it ran in its own process (``--jobs`` > 1)

Both JSON files are written atomically (a temporary file renamed over the old one), so a
killed run leaves either the old or the new record, never a torn one.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PLAN, STATE, LOG = "cell.json", "state.json", "log.txt"


@dataclass(frozen=True)
class Cell:
    """One (variant, suite, training seed) of an experiment."""

    variant: str
    suite: str
    seed: int

    @property
    def id(self) -> str:
        return f"{self.variant}/{self.suite}/seed{self.seed}"

    def directory(self, out: Path) -> Path:
        return Path(out) / "cells" / self.variant / self.suite / f"seed{self.seed}"


@contextlib.contextmanager
def file_lock(path: Path, busy: Callable[[], Exception] | None = None) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing) for the block: wait for
    it, or with ``busy`` raise ``busy()`` at once when another process holds it. The lock
    goes with the process, so a killed holder leaves nothing to clean up."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if busy is None else fcntl.LOCK_NB))
        except BlockingIOError:
            raise busy() from None
        yield
    finally:
        os.close(fd)


def canonical_sha(obj: Any) -> str:
    """SHA-256 (16 hex) of ``obj`` as canonical JSON."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object at ``path``, or None if there is none."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None


class CellState:
    """``state.json`` of one cell: steps done, each recorded as it finishes."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.path = self.directory / STATE
        self.data: dict[str, Any] = read_json(self.path) or {"steps": {}, "done": False}

    def step(self, name: str) -> dict[str, Any] | None:
        return self.data["steps"].get(name)

    def record(self, name: str, value: dict[str, Any]) -> None:
        """Record step ``name`` as done (with its finish time) and write the state."""
        self.data["steps"][name] = {**value, "finished_at": now()}
        write_json(self.path, self.data)

    def finish(self, done: bool = True) -> None:
        self.data["done"] = done
        if done:
            self.data["finished_at"] = now()
        write_json(self.path, self.data)

    @property
    def done(self) -> bool:
        return bool(self.data.get("done"))


def code_revision() -> dict[str, Any]:
    """The code that ran: ``git rev-parse HEAD`` of the package's checkout (and whether
    tracked files differ from it), else just the package version."""
    from mrest import __version__

    root = Path(__file__).resolve().parents[3]
    rev: dict[str, Any] = {"version": __version__, "git": None, "dirty": None}
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        if head.returncode == 0:
            rev["git"] = head.stdout.strip()
            status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                     "--untracked-files=no"], capture_output=True, text=True,
                                    timeout=10)
            rev["dirty"] = bool(status.stdout.strip()) if status.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return rev


def directory_bytes(path: Path) -> int:
    """Bytes of every file under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())
