"""Animated replay of a recording: GIF (Pillow), MP4 (ffmpeg) or a single PNG frame.

Frame rule: a replay of fleet times ``[t_from, t_to)`` at ``speed`` × real time and ``fps``
frames per second has ``n = ceil((t_to - t_from) / speed * fps)`` frames; frame ``i``
shows fleet time ``t_from + i * speed / fps``.

Drawing: the environment and roadmap once (blitted background), then per frame each
robot as a disc of its true radius with its id, its planned path ahead and goal (×), an
orange ring while it waits for the token (its goal as a hollow square), a gold ring while
it holds the token, red while an alert about it flashes; a clock and the counters (tasks
done, token queue) in the top-left corner and the flashing alerts at the bottom.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from matplotlib.text import Text  # noqa: E402
from PIL import Image  # noqa: E402

from planner.environment import Environment  # noqa: E402
from viz.draw import draw_environment  # noqa: E402
from viz.timeline import PALETTE, Timeline  # noqa: E402

WAIT = "#ff9900"
HOLD = "#ffd700"
ALERT = "#e41a1c"


class ReplayError(ValueError):
    """Bad replay request (one-line reason)."""


def _luminance(hex_color: str) -> float:
    v = int(hex_color[1:], 16)
    return 0.299 * (v >> 16) + 0.587 * ((v >> 8) & 255) + 0.114 * (v & 255)


def frame_times(t_from: float, t_to: float, speed: float, fps: float) -> list[float]:
    """Fleet times of the frames (see module docstring for the rule)."""
    if not (speed > 0 and fps > 0):
        raise ReplayError("--speed and --fps must be positive")
    if not t_to > t_from:
        raise ReplayError(f"empty time range: from {t_from:g} s to {t_to:g} s")
    n = math.ceil((t_to - t_from) / speed * fps - 1e-9)
    step = speed / fps
    return [t_from + i * step for i in range(n)]


class Scene:
    """A matplotlib figure of one environment; :meth:`render` draws a frame at time ``t``."""

    def __init__(
        self, env: Environment, timeline: Timeline, width_px: int = 800, step: float = 0.1
    ) -> None:
        self.tl = timeline
        bx = [p[0] for p in env.boundary]
        by = [p[1] for p in env.boundary]
        x0, x1, y0, y1 = min(bx) - 1, max(bx) + 1, min(by) - 1, max(by) + 1
        dpi = 100
        w_in = width_px / dpi
        h_in = w_in * (y1 - y0) / (x1 - x0)
        self.fig = plt.figure(figsize=(w_in, h_in), dpi=dpi)
        ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        draw_environment(env, ax, labels=False)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_axis_off()
        self.ax = ax
        ppm = width_px / (x1 - x0)  # pixels per metre
        self.decimals = max(1, math.ceil(-math.log10(step) - 1e-9)) if step < 1 else 0
        self.artists: dict[str, tuple[Circle, Text, Line2D, Line2D, Line2D]] = {}
        for r, tr in timeline.tracks.items():
            disc = Circle((0, 0), tr.radius, fc=tr.color, ec="black", lw=0.6, zorder=6)
            ax.add_patch(disc)
            size = max(4.0, min(9.0, tr.radius * ppm * 0.9 * 72 / dpi))
            ink = "black" if _luminance(tr.color) > 150 else "white"
            label = ax.text(0, 0, r, fontsize=size, ha="center", va="center", color=ink, zorder=7)
            (path,) = ax.plot([], [], "-", color=tr.color, lw=1.0, alpha=0.8, zorder=4)
            (goal,) = ax.plot([], [], "x", color=tr.color, ms=6, mew=1.6, zorder=5)
            (wgoal,) = ax.plot([], [], "s", mfc="none", mec=WAIT, ms=6, mew=1.2, zorder=5)
            self.artists[r] = (disc, label, path, goal, wgoal)
        box = {"boxstyle": "round,pad=0.3", "fc": "white", "ec": "#999999", "alpha": 0.85}
        self.clock = ax.text(
            0.01, 0.99, "", transform=ax.transAxes, va="top", ha="left", fontsize=9,
            family="monospace", bbox=box, zorder=9,
        )  # fmt: skip
        self.alert_text = ax.text(
            0.01, 0.01, "", transform=ax.transAxes, va="bottom", ha="left", fontsize=8,
            color=ALERT, zorder=9,
        )  # fmt: skip
        every = [a for arts in self.artists.values() for a in arts]
        for a in [*every, self.clock, self.alert_text]:
            a.set_animated(True)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)  # type: ignore[attr-defined]

    def render(self, t: float) -> Image.Image:
        """The frame at fleet time ``t`` as an RGB image."""
        fr = self.tl.frame(t)
        canvas = self.fig.canvas
        canvas.restore_region(self.background)  # type: ignore[attr-defined]
        for rf in fr.robots:
            disc, label, path, goal, wgoal = self.artists[rf.robot]
            disc.center = (rf.x, rf.y)
            disc.set_facecolor(ALERT if rf.alert else rf.color)
            ring = HOLD if rf.holder else WAIT if rf.waiting else "black"
            disc.set_edgecolor(ring)
            disc.set_linewidth(2.2 if ring != "black" else 0.6)
            label.set_position((rf.x, rf.y))
            if len(rf.path):
                path.set_data(rf.path[:, 0], rf.path[:, 1])
                self.ax.draw_artist(path)
            if rf.goal:
                goal.set_data([rf.goal[0]], [rf.goal[1]])
                self.ax.draw_artist(goal)
            if rf.wait_goal:
                wgoal.set_data([rf.wait_goal[0]], [rf.wait_goal[1]])
                self.ax.draw_artist(wgoal)
            self.ax.draw_artist(disc)
            self.ax.draw_artist(label)
        self.clock.set_text(
            f"t = {fr.t:6.{self.decimals}f} s\n"
            f"tasks done {fr.done}/{fr.total}\n"
            f"token queue {fr.queue}"
        )
        self.ax.draw_artist(self.clock)
        if fr.alerts:
            self.alert_text.set_text("\n".join(a[:90] for a in fr.alerts[-3:]))
            self.ax.draw_artist(self.alert_text)
        buf = canvas.buffer_rgba()  # type: ignore[attr-defined]
        w, h = canvas.get_width_height()
        return Image.frombuffer("RGBA", (w, h), bytes(buf), "raw", "RGBA", 0, 1).convert("RGB")

    def close(self) -> None:
        """Free the figure."""
        plt.close(self.fig)


def _palette(first: Image.Image) -> Image.Image:
    """One palette for every frame (first frame + marker colours; 255, so one index is free)."""
    colors = [*PALETTE, WAIT, HOLD, ALERT, "#000000", "#ffffff"]
    strip = Image.new("RGB", (first.width, 8 * len(colors)))
    for i, c in enumerate(colors):
        strip.paste(c, (0, 8 * i, first.width, 8 * (i + 1)))
    both = Image.new("RGB", (first.width, first.height + strip.height))
    both.paste(first, (0, 0))
    both.paste(strip, (0, first.height))
    return both.quantize(colors=255, method=Image.Quantize.MEDIANCUT)


Progress = Callable[[int, int], None]
"""``progress(done, total)``: ``done`` of ``total`` frames are rendered."""


def frames(
    scene: Scene, times: list[float], progress: Progress | None = None
) -> Iterator[Image.Image]:
    """Rendered frames, one per time; ``progress`` hears of each one."""
    for i, t in enumerate(times):
        yield scene.render(t)
        if progress is not None:
            progress(i + 1, len(times))


def write_gif(
    scene: Scene, times: list[float], out: Path, fps: float, progress: Progress | None = None
) -> int:
    """Write an animated GIF; returns the number of frames."""
    it = frames(scene, times, progress)
    first = next(it)
    pal = _palette(first)

    def quantized() -> Iterator[Image.Image]:
        for im in it:
            yield im.quantize(palette=pal, dither=Image.Dither.NONE)

    first.quantize(palette=pal, dither=Image.Dither.NONE).save(
        out,
        save_all=True,
        append_images=quantized(),
        duration=round(1000 / fps),
        loop=0,
        optimize=True,
        disposal=1,
    )
    return len(times)


def write_mp4(
    scene: Scene, times: list[float], out: Path, fps: float, progress: Progress | None = None
) -> int:
    """Write an H.264 MP4 through ffmpeg; :class:`ReplayError` if ffmpeg is missing."""
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise ReplayError("MP4 needs ffmpeg, which is not installed (write a .gif or .html)")
    w, h = scene.fig.canvas.get_width_height()
    cmd = [
        exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
        "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-",
        "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-c:v", "libx264",
        str(out),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdin is not None
    try:
        for im in frames(scene, times, progress):
            proc.stdin.write(im.tobytes())
    finally:
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        proc.wait()
    if proc.returncode != 0:
        raise ReplayError(f"ffmpeg failed: {err.strip().splitlines()[-1] if err else '?'}")
    return len(times)


def write_png(scene: Scene, t: float, out: Path) -> Path:
    """One frame at fleet time ``t`` as a (palette, small) PNG."""
    im = scene.render(t)
    im.quantize(palette=_palette(im), dither=Image.Dither.NONE).save(out, optimize=True)
    return out
