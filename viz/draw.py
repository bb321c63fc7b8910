"""Static pictures of environments (headless matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

from planner.environment import Environment  # noqa: E402


def draw_environment(env: Environment, ax: Any, labels: bool = True, roadmap: bool = True) -> None:
    """Draw boundary, obstacles, roadmap and endpoints of ``env`` on ``ax``."""
    ax.add_patch(MplPolygon(env.boundary, closed=True, fc="#f7f7f2", ec="#333333", lw=1.2))
    for ob in env.obstacles:
        ax.add_patch(MplPolygon(ob, closed=True, fc="#8c8c8c", ec="#555555", lw=0.6))
    rm = env.roadmap
    if roadmap and rm.n_edges:
        segs = rm.pos[rm.edges]
        ax.add_collection(LineCollection(segs, colors="#9ecae1", linewidths=0.4, zorder=1))
        for a, b in rm.oneway_pairs():  # one-way lanes: an arrow in the permitted direction
            (x0, y0), (x1, y1) = rm.pos[a], rm.pos[b]
            ax.annotate(
                "",
                (x1, y1),
                (x0, y0),
                zorder=2,
                arrowprops={"arrowstyle": "->", "color": "#3182bd", "lw": 0.8},
            )
        ax.plot(rm.pos[:, 0], rm.pos[:, 1], ".", ms=1.2, color="#6baed6", zorder=2)
    ep = rm.pos[list(env.endpoints.values())]
    ax.scatter(ep[:, 0], ep[:, 1], s=14, c="#d94801", zorder=3, label="endpoints")
    if labels:
        size = 4 if len(ep) > 80 else 6
        for name, v in env.endpoints.items():
            x, y = rm.pos[v]
            ax.annotate(name, (x, y), xytext=(2, 2), textcoords="offset points", fontsize=size)
    bx = [p[0] for p in env.boundary]
    by = [p[1] for p in env.boundary]
    ax.set_xlim(min(bx) - 1, max(bx) + 1)
    ax.set_ylim(min(by) - 1, max(by) + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def mark_doctor(
    env: Environment, ax: Any, dropped: dict[str, Any], blocking: Sequence[str]
) -> None:
    """Mark endpoints the doctor dropped (red x, ``dropped``: name -> position) and those
    that block a failing pair (black ring), with a legend."""
    if dropped:
        xy = [tuple(p) for p in dropped.values()]
        ax.scatter(
            *zip(*xy, strict=True), s=60, marker="x", c="#cb181d", lw=1.6, zorder=4, label="dropped"
        )
        for name, (x, y) in dropped.items():
            ax.annotate(
                name,
                (x, y),
                xytext=(2, -7),
                textcoords="offset points",
                fontsize=6,
                color="#cb181d",
            )
    pos = {
        **{n: env.endpoint_position(n) for n in env.endpoints if n in blocking},
        **{n: p for n, p in dropped.items() if n in blocking},
    }
    if pos:
        ax.scatter(
            *zip(*pos.values(), strict=True),
            s=110,
            facecolors="none",
            edgecolors="#000000",
            lw=1.0,
            zorder=5,
            label="blocking a pair",
        )
    ax.legend(loc="upper right", fontsize=6)


def save_environment_png(
    env: Environment,
    out: str | Path,
    labels: bool = True,
    dropped: dict[str, Any] | None = None,
    blocking: Sequence[str] = (),
    title: str | None = None,
) -> Path:
    """Render ``env`` to a PNG at ``out`` and return the path; ``dropped`` (name ->
    position) and ``blocking`` endpoint names are marked (see :func:`mark_doctor`)."""
    bx = [p[0] for p in env.boundary]
    by = [p[1] for p in env.boundary]
    w, h = max(bx) - min(bx), max(by) - min(by)
    scale = 14.0 / max(w, h)
    fig, ax = plt.subplots(figsize=(max(4.0, w * scale), max(3.0, h * scale) + 0.6), dpi=150)
    draw_environment(env, ax, labels=labels)
    if dropped or blocking:
        mark_doctor(env, ax, dropped or {}, blocking)
    rm = env.roadmap
    ax.set_title(
        title
        or f"{env.name}: {rm.n_vertices} vertices, {rm.n_edges} edges, "
        f"{len(env.endpoints)} endpoints, r = {env.robot.radius:g} m",
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path)
    plt.close(fig)
    return path
