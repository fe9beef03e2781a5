"""MP4 of one episode for a person to look at: both cameras side by side, and a strip under
them that shows when each stage ran and how stale each input of the actions was.

One video frame per sample of the first camera (its native rate); the other cameras show their
latest sample at or before that time (the schedule's own primitive). The strip is drawn once
for the whole episode with matplotlib; a cursor moves along it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mrest.eval.rollout import EpisodeTrace
from mrest.eval.timeline import Timeline, draw_timeline
from mrest.schedule import latest_at_or_before
from mrest.streams import NS_PER_S

CURSOR_RGB = (220, 30, 30)


def _upscale(img: np.ndarray, height: int) -> np.ndarray:
    """(h, w, 3) -> (~height, ~w*height/h, 3) by integer nearest-neighbour repetition."""
    k = max(1, height // img.shape[0])
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def _pad_to(img: np.ndarray, height: int, width: int) -> np.ndarray:
    out = np.zeros((height, width, 3), np.uint8)
    out[: img.shape[0], : img.shape[1]] = img[:height, :width]
    return out


def _round_up(x: int, m: int = 16) -> int:
    return -(-x // m) * m


def render_strip(tl: Timeline, width: int, height: int = 200, title: str = ""
                 ) -> tuple[np.ndarray, float, float]:
    """The timeline strip as (height, width, 3) uint8, plus the pixel columns of t=0 and t=end
    (see :func:`mrest.eval.timeline.draw_timeline` for what it shows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dpi = 100
    fig, (ax_t, ax_s) = plt.subplots(2, 1, figsize=(width / dpi, height / dpi), dpi=dpi,
                                     sharex=True, gridspec_kw={"height_ratios": [1, 1.3]})
    draw_timeline(ax_t, ax_s, tl)
    if title:
        ax_t.set_title(title, fontsize=7)
    fig.subplots_adjust(left=0.13, right=0.98, top=0.88 if title else 0.97, bottom=0.17,
                        hspace=0.15)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    end_s = max(tl.end_ns, 1) / NS_PER_S
    x0 = float(ax_s.transData.transform((0.0, 0.0))[0])
    x1 = float(ax_s.transData.transform((end_s, 0.0))[0])
    plt.close(fig)
    return img, x0, x1


def compose_frames(trace: EpisodeTrace, camera_height: int = 192, title: str = ""
                   ) -> list[np.ndarray]:
    """Every video frame as (H, W, 3) uint8, H and W multiples of 16."""
    cams = list(trace.streams)
    if not cams:
        raise ValueError("the trace holds no camera samples")
    times = {c: np.array([t for t, _ in trace.streams[c]], np.int64) for c in cams}
    frames_t = times[cams[0]]
    tiles = [_upscale(trace.streams[c][0][1], camera_height) for c in cams]
    cam_h = max(t.shape[0] for t in tiles)
    width = _round_up(sum(t.shape[1] for t in tiles))
    tl = Timeline.from_records(trace.records, trace.stages, trace.end_ns)
    title = f"{title}   [{' | '.join(cams)}]" if title else " | ".join(cams)
    strip, x0, x1 = render_strip(tl, width, title=title)
    strip_h = strip.shape[0]
    height = _round_up(cam_h + strip_h)
    frames = []
    for t in frames_t:
        row = [_upscale(trace.streams[c][max(int(latest_at_or_before(times[c], int(t))), 0)][1],
                        camera_height) for c in cams]
        top = np.concatenate([_pad_to(r, cam_h, r.shape[1]) for r in row], axis=1)
        bottom = strip.copy()
        col = int(round(x0 + (x1 - x0) * t / max(trace.end_ns, 1)))
        bottom[:, max(col - 1, 0): col + 1] = CURSOR_RGB
        frame = np.zeros((height, width, 3), np.uint8)
        frame[:cam_h, : top.shape[1]] = top[:, :width]
        frame[cam_h: cam_h + strip_h, : strip.shape[1]] = bottom[:, :width]
        frames.append(frame)
    return frames


def write_episode_video(trace: EpisodeTrace, path: Path, title: str = "",
                        camera_height: int = 192) -> Path:
    """Write the episode as H.264 MP4 at the first camera's mean rate; returns the path."""
    import imageio.v2 as imageio

    frames = compose_frames(trace, camera_height, title)
    t = np.array([s for s, _ in next(iter(trace.streams.values()))], np.float64)
    fps = float((len(t) - 1) / ((t[-1] - t[0]) / NS_PER_S)) if len(t) > 1 else 30.0
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                            macro_block_size=16, ffmpeg_log_level="error") as w:
        for f in frames:
            w.append_data(f)
    return path
