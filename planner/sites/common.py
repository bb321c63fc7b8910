"""Shared pieces of the site importers: options, import results, grids to polygons.

Every importer is a pure function from a file path and :class:`SiteOptions` to a
:class:`SiteImport` (the :class:`~planner.environment.Environment` plus notes for the user
on what was ignored or chosen). Units: metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner.environment import EnvError, Environment, Point


@dataclass(frozen=True)
class SiteOptions:
    """How to import a site file (every field optional; importers ignore what they don't use).

    * ``graph``: Open-RMF navigation graph (``graph_idx``); default: the one with most lanes.
    * ``level``: Open-RMF level name; default: the first level that has lanes of the graph.
    * ``fleet_config``: Open-RMF fleet config YAML (``footprint`` = radius, ``linear`` = v_max).
    * ``radius`` / ``vmax``: body radius (m) / top speed (m/s), overriding the fleet config.
    * ``cell``: metres per MovingAI cell; ``connect``: 4 or 8 (MovingAI neighbourhood).
    * ``endpoints``: ``"auto"`` (choose well-formed endpoints) or a YAML file of named poses.
    * ``max_endpoints``: upper bound for ``endpoints=auto``.
    * ``spacing``: roadmap grid spacing (m) on occupancy maps (default 1.3 m, or 4r if larger).
    """

    graph: int | None = None
    level: str | None = None
    fleet_config: str | None = None
    radius: float | None = None
    vmax: float | None = None
    cell: float = 1.0
    connect: int = 8
    endpoints: str | None = None
    max_endpoints: int = 60
    spacing: float | None = None

    def with_(self, **kw: Any) -> SiteOptions:
        """A copy with the given fields replaced (``None`` values are skipped)."""
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


#: spec keys accepted after ``#`` in a site name, with their converters
SPEC_KEYS: dict[str, Any] = {
    "graph": int,
    "level": str,
    "fleet": str,
    "fleet_config": str,
    "radius": float,
    "vmax": float,
    "cell": float,
    "connect": int,
    "endpoints": str,
    "max_endpoints": int,
    "spacing": float,
}


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """Split ``FILE#key=value,key=value`` into the path and the option overrides."""
    if "#" not in spec:
        return spec, {}
    path, _, tail = spec.rpartition("#")
    out: dict[str, Any] = {}
    for item in filter(None, (x.strip() for x in tail.split(","))):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in SPEC_KEYS:
            known = ", ".join(sorted(SPEC_KEYS))
            raise EnvError(f"{spec}: bad site option {item!r} (expected key=value, keys: {known})")
        try:
            out["fleet_config" if key == "fleet" else key] = SPEC_KEYS[key](value.strip())
        except ValueError:
            raise EnvError(f"{spec}: site option {key} has a bad value {value!r}") from None
    return path, out


@dataclass
class SiteImport:
    """An imported environment with notes (what was chosen, ignored or not supported)."""

    env: Environment
    notes: list[str] = field(default_factory=list)


def read_yaml(path: str | Path, what: str) -> Any:
    """Parse a YAML file; :class:`EnvError` with one line if it is missing or malformed."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise EnvError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise EnvError(f"{p}: cannot read {what} ({exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise EnvError(f"{p}: malformed YAML{where}") from None


def blocked_rectangles(blocked: np.ndarray, cell: float, origin: Point) -> list[list[Point]]:
    """Blocked cells of a grid (row 0 = south) as few axis-aligned rectangles (metres).

    Runs of blocked cells along each row are merged with identical runs of the rows above.
    """
    h, w = blocked.shape
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    rects: list[tuple[int, int, int, int]] = []
    for r in range(h + 1):
        runs: set[tuple[int, int]] = set()
        if r < h:
            row = np.concatenate([[False], blocked[r], [False]]).astype(np.int8)
            d = np.diff(row)
            starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
            runs = set(zip(starts.tolist(), ends.tolist(), strict=True))
        for run in list(open_runs):
            if run not in runs:
                rects.append((run[0], open_runs.pop(run), run[1], r))
        for run in runs:
            open_runs.setdefault(run, r)
    ox, oy = origin
    return [
        [
            (ox + c0 * cell, oy + r0 * cell),
            (ox + c1 * cell, oy + r0 * cell),
            (ox + c1 * cell, oy + r1 * cell),
            (ox + c0 * cell, oy + r1 * cell),
        ]
        for c0, r0, c1, r1 in rects
    ]


def read_named_points(path: str | Path) -> dict[str, Point]:
    """Named poses from YAML: ``{name: [x, y(, yaw)]}`` or a list of ``{name, x, y}``."""
    raw = read_yaml(path, "endpoints")
    items: list[tuple[Any, Any]] = []
    if isinstance(raw, dict):
        raw = raw.get("endpoints", raw)
    if isinstance(raw, dict):
        items = list(raw.items())
    elif isinstance(raw, list):
        for i, d in enumerate(raw):
            if not (isinstance(d, dict) and {"name", "x", "y"} <= set(d)):
                raise EnvError(f"{path}: entry {i} needs name, x and y")
            items.append((d["name"], [d["x"], d["y"]]))
    else:
        raise EnvError(f"{path}: expected a mapping name: [x, y] or a list of {{name, x, y}}")
    out: dict[str, Point] = {}
    for name, xy in items:
        try:
            x, y = float(xy[0]), float(xy[1])
        except (TypeError, ValueError, IndexError, KeyError):
            raise EnvError(f"{path}: pose {name!r} is not [x, y]") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise EnvError(f"{path}: pose {name!r} has a non-finite coordinate")
        out[str(name)] = (x, y)
    if not out:
        raise EnvError(f"{path}: no poses")
    return out
