"""Static pictures of environments (headless matplotlib)."""

from __future__ import annotations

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


def save_environment_png(env: Environment, out: str | Path, labels: bool = True) -> Path:
    """Render ``env`` to a PNG at ``out`` and return the path."""
    bx = [p[0] for p in env.boundary]
    by = [p[1] for p in env.boundary]
    w, h = max(bx) - min(bx), max(by) - min(by)
    scale = 14.0 / max(w, h)
    fig, ax = plt.subplots(figsize=(max(4.0, w * scale), max(3.0, h * scale) + 0.6), dpi=150)
    draw_environment(env, ax, labels=labels)
    rm = env.roadmap
    ax.set_title(
        f"{env.name}: {rm.n_vertices} vertices, {rm.n_edges} edges, "
        f"{len(env.endpoints)} endpoints, r = {env.robot.radius:g} m",
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path)
    plt.close(fig)
    return path
