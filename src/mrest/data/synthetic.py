"""A synthetic multi-rate dataset for tests and benchmarks (no simulator needed).

Streams (nominal rates as in the paper): two cameras at ~30 Hz with capture jitter and optional
dropped frames, force-torque and proprioception at ~250 Hz, the action at exactly 75 Hz.
Sample contents encode where they came from, so tests can check which sample was picked:

* images: pixel ``[0, 0, 0]`` = sample index mod 256, ``[0, 0, 1]`` = episode mod 256,
  ``[0, 0, 2]`` = 0 for the third-person camera and 1 for the wrist camera;
* vectors (force-torque, proprio, action): element 0 = capture time in seconds, element 1 =
  sample index, element 2 = episode index, the rest smooth functions of time.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mrest.schedule import tick_times_ns
from mrest.streams import NS_PER_S, StageSpec, StreamKind, StreamSpec

SYNTHETIC_TASKS = (
    ("pick", "pick up the red block"),
    ("push", "push the blue cube to the left"),
    ("stack", "stack the green block on the yellow block"),
)


def synthetic_streams(image_hw: tuple[int, int] = (32, 32), camera_hz: float = 30.0,
                      sensor_hz: float = 250.0, action_hz: float = 75.0,
                      action_dim: int = 7) -> list[StreamSpec]:
    """The stream specs written by :func:`write_synthetic_dataset`."""
    h, w = image_hw
    return [
        StreamSpec("third_person_rgb", StreamKind.RGB, (h, w, 3), "uint8", camera_hz),
        StreamSpec("wrist_rgb", StreamKind.RGB, (h, w, 3), "uint8", camera_hz),
        StreamSpec("force_torque", StreamKind.FORCE_TORQUE, (6,), "float32", sensor_hz),
        StreamSpec("proprio", StreamKind.PROPRIO, (8,), "float32", sensor_hz),
        StreamSpec("action", StreamKind.ACTION, (action_dim,), "float32", action_hz),
    ]


def synthetic_stages(slow_hz: float = 5.0, mid_hz: float = 20.0, fast_hz: float = 75.0,
                     latency_s: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[StageSpec, ...]:
    """The paper's slow -> mid -> fast chain over the synthetic streams."""
    return (
        StageSpec("slow", slow_hz, ("third_person_rgb",), latency_s=latency_s[0]),
        StageSpec("mid", mid_hz, ("wrist_rgb",), ("slow",), latency_s=latency_s[1]),
        StageSpec("fast", fast_hz, ("force_torque", "proprio"), ("mid",),
                  latency_s=latency_s[2]),
    )


def synthetic_times(rate_hz: float, seconds: float, rng: np.random.Generator,
                    jitter: float = 0.0, drop_prob: float = 0.0) -> np.ndarray:
    """Capture times ``k / rate + U(0, jitter) / rate`` (ns, strictly increasing), some dropped.

    ``jitter`` is a fraction of the period (< 1 keeps the order); ``drop_prob`` drops samples
    independently (the first is kept so every episode has at least one sample).
    """
    period = NS_PER_S / rate_hz
    n = int(np.floor(seconds * rate_hz)) + 1
    t = np.floor(np.arange(n) * period + rng.uniform(0.0, jitter, n) * period).astype(np.int64)
    t = t[t <= int(seconds * NS_PER_S)]
    if drop_prob > 0 and t.size > 1:
        keep = rng.random(t.size) >= drop_prob
        keep[0] = True
        t = t[keep]
    return t


def _vector_samples(t: np.ndarray, dim: int, episode: int) -> np.ndarray:
    s = t.astype(np.float64) / NS_PER_S  # (N,)
    x = np.empty((t.size, dim), dtype=np.float32)
    x[:, 0] = s
    if dim > 1:
        x[:, 1] = np.arange(t.size)
    if dim > 2:
        x[:, 2] = episode
    for d in range(3, dim):
        x[:, d] = np.sin((d + 1) * s + episode)
    return x


def _image_samples(n: int, hw: tuple[int, int], episode: int, camera_id: int,
                   rng: np.random.Generator) -> np.ndarray:
    x = rng.integers(0, 256, size=(n, *hw, 3), dtype=np.uint8)  # (N, H, W, 3) noise texture
    x[:, 0, 0, 0] = np.arange(n) % 256
    x[:, 0, 0, 1] = episode % 256
    x[:, 0, 0, 2] = camera_id
    return x


def write_synthetic_dataset(path: str | Path, episodes: int = 3, seconds: float = 2.0,
                            image_hw: tuple[int, int] = (32, 32), seed: int = 0,
                            camera_jitter: float = 0.3, sensor_jitter: float = 0.2,
                            drop_prob: float = 0.0, splits: Sequence[str] = ("train",),
                            camera_hz: float = 30.0, sensor_hz: float = 250.0,
                            action_hz: float = 75.0, durable: bool = False) -> Path:
    """Write (or append to) a synthetic multi-rate dataset at ``path`` and return the path.

    Episode ``i`` gets task ``SYNTHETIC_TASKS[i % 3]`` and split ``splits[i % len(splits)]``;
    ``meta`` holds its seed. ``durable=False`` skips fsync (fine for tests).
    """
    from mrest.data.store import DatasetWriter

    path = Path(path)
    specs = synthetic_streams(image_hw, camera_hz, sensor_hz, action_hz)
    # the synthetic suite declares its chain like every suite does (its record is the owner)
    suite = {"name": "synthetic", "tasks": [t for t, _ in SYNTHETIC_TASKS],
             "default_stages": [st.to_dict() for st in synthetic_stages()]}
    rng = np.random.default_rng(seed)
    with DatasetWriter.open_or_create(path, specs, suite, durable=durable) as w:
        for _ in range(episodes):
            i = w.num_episodes
            task, instruction = SYNTHETIC_TASKS[i % len(SYNTHETIC_TASKS)]
            with w.episode(instruction, split=splits[i % len(splits)], task=task,
                           meta={"seed": seed, "synthetic": True}) as ep:
                for cam_id, name in enumerate(("third_person_rgb", "wrist_rgb")):
                    t = synthetic_times(camera_hz, seconds, rng, camera_jitter, drop_prob)
                    ep.add_many(name, t, _image_samples(t.size, image_hw, i, cam_id, rng))
                for name, dim in (("force_torque", 6), ("proprio", 8)):
                    t = synthetic_times(sensor_hz, seconds, rng, sensor_jitter)
                    ep.add_many(name, t, _vector_samples(t, dim, i))
                t = tick_times_ns(action_hz, int(seconds * NS_PER_S))
                ep.add_many("action", t, _vector_samples(t, specs[-1].shape[0], i))
                ep.commit(t_end_ns=int(seconds * NS_PER_S))
    return path
