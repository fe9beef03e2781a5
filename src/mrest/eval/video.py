"""MP4 of one episode for a person to look at: both cameras side by side, and a strip under
them that shows when each stage ran and how stale each input of the actions was.

One video frame per sample of the first camera (its native rate); the other cameras show their
latest sample at or before that time (the schedule's own primitive). Under the cameras:

* a header line: the instruction, the camera names and the current time;
* a strip that scrolls with time, a ``window_s`` window centred on the current time (red line):
  one row of tick marks per stage, then the staleness of every input behind each action
  (:func:`mrest.eval.timeline.draw_timeline`). It is drawn once for the whole episode, wide,
  with matplotlib and cropped per frame, so a long episode stays readable and cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mrest.eval.rollout import EpisodeTrace
from mrest.eval.timeline import Timeline, draw_timeline
from mrest.schedule import latest_at_or_before
from mrest.streams import NS_PER_S

CURSOR_RGB = (220, 30, 30)
DPI = 100


def _upscale(img: np.ndarray, height: int) -> np.ndarray:
    """(h, w, 3) -> (~height, ~w*height/h, 3) by integer nearest-neighbour repetition."""
    k = max(1, height // img.shape[0])
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def _round_up(x: int, m: int = 16) -> int:
    return -(-x // m) * m


def _figure_rgb(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


@dataclass
class ScrollingStrip:
    """The whole-episode strip drawn wide; :meth:`at` crops the window around a time."""

    labels: np.ndarray
    """(H, label_w, 3) the fixed left margin (stage names, axis labels)."""
    body: np.ndarray
    """(H, pad + data_w + pad, 3) the plotted area, padded with white by half a window."""
    x0: float
    """Column of t = 0 in ``body``."""
    px_per_s: float
    half: int
    """Half the window width in pixels."""

    def at(self, t_ns: int) -> np.ndarray:
        """(H, label_w + 2 * half, 3) the strip at time ``t_ns`` with the cursor in the middle."""
        c = int(round(self.x0 + self.px_per_s * t_ns / NS_PER_S))
        window = self.body[:, c - self.half: c + self.half].copy()
        window[:, self.half - 1: self.half + 1] = CURSOR_RGB
        return np.concatenate([self.labels, window], axis=1)


def render_scrolling_strip(tl: Timeline, width: int, window_s: float = 1.0, height: int = 190,
                           label_w: int = 56) -> ScrollingStrip:
    """Draw the timeline at ``(width - label_w) / window_s`` pixels per second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    half = (width - label_w) // 2
    px_per_s = 2 * half / window_s
    end_s = max(tl.end_ns, 1) / NS_PER_S
    right = 8
    fig_w = label_w + int(np.ceil(end_s * px_per_s)) + right
    fig, (ax_t, ax_s) = plt.subplots(2, 1, figsize=(fig_w / DPI, height / DPI), dpi=DPI,
                                     sharex=True, gridspec_kw={"height_ratios": [1, 1.3]})
    draw_timeline(ax_t, ax_s, tl)
    ax_s.set_xlim(0.0, end_s)
    ax_s.xaxis.set_major_locator(matplotlib.ticker.MultipleLocator(max(window_s / 4, 0.05)))
    ax_s.set_xlabel("")
    if ax_s.get_legend() is not None:
        ax_s.get_legend().remove()
    fig.subplots_adjust(left=label_w / fig_w, right=1 - right / fig_w, top=0.97, bottom=0.12,
                        hspace=0.12)
    img = _figure_rgb(fig)
    x0 = float(ax_s.transData.transform((0.0, 0.0))[0])
    plt.close(fig)
    labels = img[:, :label_w]
    pad = np.full((img.shape[0], half + 2, 3), 255, np.uint8)
    body = np.concatenate([pad, img[:, label_w:], pad], axis=1)
    return ScrollingStrip(labels, body, x0 - label_w + pad.shape[1], px_per_s, half)


def render_header(text: str, width: int, legend: list[str], height: int = 34) -> np.ndarray:
    """(height, width, 3): the instruction and camera names, and a legend of the staleness
    lines (same colours as the strip)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    fig.text(0.01, 0.72, text, fontsize=7, va="center")
    x = 0.01
    for i, name in enumerate(legend):
        fig.text(x, 0.25, f"-- {name}", fontsize=6, color=f"C{i}", va="center")
        x += 0.02 + 0.0105 * len(name) * 600 / max(width, 1)
    img = _figure_rgb(fig)
    plt.close(fig)
    return img


def compose_frames(trace: EpisodeTrace, camera_height: int = 192, title: str = "",
                   window_s: float = 1.0) -> list[np.ndarray]:
    """Every video frame as (H, W, 3) uint8, H and W multiples of 16."""
    cams = list(trace.streams)
    if not cams:
        raise ValueError("the trace holds no camera samples")
    times = {c: np.array([t for t, _ in trace.streams[c]], np.int64) for c in cams}
    tiles = [_upscale(trace.streams[c][0][1], camera_height) for c in cams]
    cam_h = max(t.shape[0] for t in tiles)
    width = _round_up(max(sum(t.shape[1] for t in tiles), 320))
    tl = Timeline.from_records(trace.records, trace.stages, trace.end_ns)
    strip = render_scrolling_strip(tl, width, window_s)
    text = f"{title}   [{' | '.join(cams)}]" if title else " | ".join(cams)
    header = render_header(text, width, list(tl.action_staleness_ns))
    rows_h = cam_h + header.shape[0] + strip.body.shape[0]
    height = _round_up(rows_h)
    frames = []
    for t in times[cams[0]]:
        frame = np.zeros((height, width, 3), np.uint8)
        x = 0
        for c in cams:
            i = max(int(latest_at_or_before(times[c], int(t))), 0)
            tile = _upscale(trace.streams[c][i][1], camera_height)[:cam_h, : width - x]
            frame[: tile.shape[0], x: x + tile.shape[1]] = tile
            x += tile.shape[1]
        frame[cam_h: cam_h + header.shape[0]] = header[:, :width]
        s = strip.at(int(t))[:, :width]
        frame[cam_h + header.shape[0]: rows_h, : s.shape[1]] = s
        frames.append(frame)
    return frames


def write_episode_video(trace: EpisodeTrace, path: Path, title: str = "",
                        camera_height: int = 192, window_s: float = 1.0) -> Path:
    """Write the episode as H.264 MP4 at the first camera's mean rate; returns the path."""
    import imageio.v2 as imageio

    frames = compose_frames(trace, camera_height, title, window_s)
    t = np.array([s for s, _ in next(iter(trace.streams.values()))], np.float64)
    fps = float((len(t) - 1) / ((t[-1] - t[0]) / NS_PER_S)) if len(t) > 1 else 30.0
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                            macro_block_size=16, ffmpeg_log_level="error") as w:
        for f in frames:
            w.append_data(f)
    return path
