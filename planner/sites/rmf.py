"""Open-RMF sites: traffic-editor ``*.building.yaml`` files and generated nav-graph YAML.

Building file (per level, image pixels with y down): the scale s (m/px) is the mean of
``distance / pixel length`` over the level's ``measurements``; a vertex (x, y) px lies at
(s x, -s y) m (as building_map_generator does for ``coordinate_system: reference_image``;
``cartesian_meters`` files are taken as metres, y up). Read per level: ``vertices``
(name and flags), ``lanes`` of one ``graph_idx`` (``bidirectional`` false = one-way from
the first vertex to the second) and ``walls`` (thin rectangle obstacles, ``WALL``
thick). Ignored: doors (taken as open), floors, models, layers (their ``transform`` only
aligns an overlay image), fiducials, crowd_sim; lifts are not supported yet (lanes stay
per level). Nav-graph YAML (``building_map_generator nav``): ``levels.L.vertices`` as
[x, y, {name, flags}] in metres and ``levels.L.lanes`` as [from, to, params], one entry per
direction. Endpoints: named waypoints and every vertex flagged as parking spot, charger,
holding point, pickup dispenser or drop-off ingestor; with ``endpoints=auto`` only as many
of them as :func:`planner.doctor.fix_endpoints` keeps well-formed.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from planner.environment import EnvError, Environment, Point, Roadmap, RobotSpec
from planner.sites.common import SiteImport, SiteOptions, read_yaml

#: Wall thickness (m) of the obstacle drawn along each wall segment.
WALL = 0.1
#: Margin (m) of the workspace rectangle around everything on the level.
MARGIN = 1.0
#: The default body when neither a fleet config nor a radius is given (tinyRobot's).
DEFAULT_RADIUS = 0.3
FLAGS = (
    "is_parking_spot",
    "is_charger",
    "is_holding_point",
    "pickup_dispenser",
    "dropoff_ingestor",
)


def _param(raw: Any) -> Any:
    """A traffic-editor parameter ``[type, value]`` (or a plain value) as its value."""
    if isinstance(raw, list) and len(raw) == 2 and isinstance(raw[0], int):
        return raw[1]
    return raw


def _is_endpoint(name: str, params: dict[str, Any]) -> bool:
    return bool(name) or any(
        bool(_param(params.get(f))) and _param(params.get(f)) != "" for f in FLAGS
    )


def read_fleet_config(path: str | Path) -> tuple[float | None, float | None]:
    """(footprint radius, top linear speed) from an Open-RMF fleet config YAML."""
    raw = read_yaml(path, "fleet config")
    fleet = raw.get("rmf_fleet") if isinstance(raw, dict) else None
    if not isinstance(fleet, dict):
        raise EnvError(f"{path}: not an Open-RMF fleet config (no 'rmf_fleet' section)")
    try:
        radius = fleet.get("profile", {}).get("footprint")
        linear = fleet.get("limits", {}).get("linear")
        vmax = float(linear[0]) if linear else None
        r = float(radius) if radius is not None else None
    except (AttributeError, TypeError, ValueError, IndexError):
        raise EnvError(f"{path}: profile.footprint and limits.linear must be numbers") from None
    if r is not None and not r > 0:
        raise EnvError(f"{path}: footprint must be positive")
    return r, vmax


def _robot(opts: SiteOptions, notes: list[str]) -> RobotSpec:
    r: float | None = None
    v: float | None = None
    if opts.fleet_config:
        r, v = read_fleet_config(opts.fleet_config)
    r = opts.radius if opts.radius is not None else r
    v = opts.vmax if opts.vmax is not None else v
    if r is None:
        notes.append(f"no fleet config or radius given: body radius {DEFAULT_RADIUS} m")
        r = DEFAULT_RADIUS
    return RobotSpec(radius=r, vmax=v or 1.0)


def _level_scale(where: str, level: dict[str, Any], verts: list[Any]) -> float:
    ratios = []
    for m in level.get("measurements") or []:
        try:
            a, b, params = int(m[0]), int(m[1]), m[2]
            d = float(_param(params["distance"]))
            px = math.dist(verts[a][:2], verts[b][:2])
        except (IndexError, KeyError, TypeError, ValueError):
            raise EnvError(
                f"{where}: a measurement is malformed or names a missing vertex"
            ) from None
        if px > 0 and d > 0:
            ratios.append(d / px)
    if not ratios:
        raise EnvError(f"{where}: no measurements to scale pixels to metres")
    return float(np.mean(ratios))


def _lanes_by_graph(levels: dict[str, Any]) -> Counter[int]:
    count: Counter[int] = Counter()
    for lv in levels.values():
        for lane in (lv or {}).get("lanes") or []:
            params = lane[2] if len(lane) > 2 and isinstance(lane[2], dict) else {}
            count[int(_param(params.get("graph_idx", 0)) or 0)] += 1
    return count


def _pick(
    where: str, levels: dict[str, Any], opts: SiteOptions, notes: list[str]
) -> tuple[str, int]:
    """The level and graph to import (defaults: the graph with most lanes, its first level)."""
    if not isinstance(levels, dict) or not levels:
        raise EnvError(f"{where}: no levels")
    graphs = _lanes_by_graph(levels)
    if not graphs:
        raise EnvError(f"{where}: no lanes on any level")
    if opts.graph is None:
        graph = max(sorted(graphs), key=lambda g: graphs[g])
        if len(graphs) > 1:
            notes.append(f"graphs {sorted(graphs)}: imported graph {graph} (most lanes)")
    else:
        graph = opts.graph
        if graph not in graphs:
            have = ", ".join(str(g) for g in sorted(graphs))
            raise EnvError(f"{where}: no lanes with graph_idx {graph} (graphs present: {have})")
    with_graph = [
        name
        for name, lv in levels.items()
        if any(_lane_graph(ln) == graph for ln in (lv or {}).get("lanes") or [])
    ]
    if opts.level is None:
        level = with_graph[0]
        if len(levels) > 1:
            notes.append(f"levels {', '.join(levels)}: imported {level} (choose with --level)")
    else:
        level = opts.level
        if level not in levels:
            raise EnvError(f"{where}: no level {level!r} (levels: {', '.join(levels)})")
        if level not in with_graph:
            raise EnvError(f"{where}: level {level} has no lanes of graph {graph}")
    return level, graph


def _lane_graph(lane: Any) -> int:
    params = lane[2] if len(lane) > 2 and isinstance(lane[2], dict) else {}
    return int(_param(params.get("graph_idx", 0)) or 0)


def _assemble(
    where: str,
    name: str,
    verts: list[tuple[Point, str, dict[str, Any]]],
    lanes: list[tuple[int, int, bool]],
    walls: list[tuple[Point, Point]],
    robot: RobotSpec,
    notes: list[str],
) -> Environment:
    """Roadmap from the lanes (only vertices they use), endpoints, wall obstacles."""
    used: list[int] = []
    for k, (a, b, _) in enumerate(lanes):
        for v in (a, b):
            if not 0 <= v < len(verts):
                raise EnvError(
                    f"{where}: lane {k} joins vertex {v}, which does not exist "
                    f"({len(verts)} vertices on the level)"
                )
    for a, b, _ in lanes:
        for v in (a, b):
            if v not in used:
                used.append(v)
    used.sort()
    idx = {v: i for i, v in enumerate(used)}
    names: list[str] = []
    taken: set[str] = set()
    for v in used:
        n = verts[v][1] or f"v{v}"
        if n in taken:
            notes.append(f"waypoint name {n!r} used twice: the second is v{v}")
            n = f"v{v}"
        taken.add(n)
        names.append(n)
    pairs = {
        (a, b) for a, b, two in lanes if a != b for a, b in ([(a, b), (b, a)] if two else [(a, b)])
    }
    two_way = [(idx[a], idx[b]) for a, b in pairs if (b, a) in pairs and a < b]
    one_way = [(idx[a], idx[b]) for a, b in pairs if (b, a) not in pairs]
    rm = Roadmap(names, [verts[v][0] for v in used], two_way, one_way)
    endpoints = {names[i]: i for i, v in enumerate(used) if _is_endpoint(verts[v][1], verts[v][2])}
    off = [
        verts[v][1]
        for v in range(len(verts))
        if v not in idx and _is_endpoint(verts[v][1], verts[v][2])
    ]
    if off:
        notes.append(
            f"{len(off)} named waypoints are on no lane of the graph: "
            + ", ".join(map(str, off[:8]))
        )
    if one_way:
        notes.append(f"{len(one_way)} one-way lanes")
    obstacles = [_wall_rect(p, q) for p, q in walls if math.dist(p, q) > 1e-9]
    close = _lanes_near_walls(rm, obstacles, robot.radius)
    if close:
        notes.append(
            f"{len(close)} lanes pass within the body radius of a wall: " + ", ".join(close[:5])
        )
    pts = np.array([v[0] for v in verts] + [p for w in walls for p in w], dtype=float)
    x0, y0 = pts.min(axis=0) - MARGIN
    x1, y1 = pts.max(axis=0) + MARGIN
    env = Environment(
        name=name,
        boundary=[(x0, y0), (x1, y0), (x1, y1), (x0, y1)],
        obstacles=obstacles,
        roadmap=rm,
        endpoints=endpoints,
        robot=robot,
        source=where,
    )
    env.validate()
    return env


def _finish(env: Environment, opts: SiteOptions, notes: list[str]) -> SiteImport:
    """``endpoints=auto``: keep as many of the file's endpoints as stay well-formed."""
    if opts.endpoints is None:
        return SiteImport(env, notes)
    if opts.endpoints != "auto":
        raise EnvError(
            f"{env.source}: building files name their own endpoints; --endpoints takes 'auto'"
        )
    from planner.doctor import fix_endpoints

    res = fix_endpoints(env)
    notes.append(
        f"endpoints auto: kept {len(res.kept)} of {len(res.original)} "
        f"(dropped {', '.join(d.name for d in res.dropped) or 'none'})"
    )
    return SiteImport(res.env, notes)


def _lanes_near_walls(rm: Roadmap, walls: list[list[Point]], radius: float) -> list[str]:
    """Lanes (``a-b``) a disc of ``radius`` cannot drive without touching a wall."""
    if not walls or not rm.n_edges:
        return []
    import shapely
    from shapely.geometry import Polygon

    tree = shapely.STRtree([Polygon(w) for w in walls])
    lines = shapely.linestrings(rm.pos[rm.edges])
    hit = np.unique(tree.query(lines, predicate="dwithin", distance=radius)[0])
    return [f"{rm.names[rm.edges[j, 0]]}-{rm.names[rm.edges[j, 1]]}" for j in hit.tolist()]


def _wall_rect(p: Point, q: Point) -> list[Point]:
    """A rectangle WALL thick along the segment p-q (including the ends' half-thickness)."""
    d = np.subtract(q, p) / math.dist(p, q) * WALL / 2
    n = np.array([-d[1], d[0]])
    a, b = np.asarray(p) - d, np.asarray(q) + d
    return [tuple(map(float, x)) for x in (a - n, b - n, b + n, a + n)]  # type: ignore[misc]


def _vertex(where: str, k: int, raw: Any) -> tuple[float, float, str, dict[str, Any]]:
    try:
        x, y = float(raw[0]), float(raw[1])
    except (IndexError, TypeError, ValueError):
        raise EnvError(f"{where}: vertex {k} has no x, y coordinates") from None
    name, params = "", {}
    for extra in raw[2:]:
        if isinstance(extra, str):
            name = extra
        elif isinstance(extra, dict):
            params = extra
    if "name" in params:
        name = str(_param(params["name"]) or "")
    return x, y, name, params


def _lanes(where: str, level: dict[str, Any], graph: int, nav: bool) -> list[tuple[int, int, bool]]:
    out = []
    for k, lane in enumerate(level.get("lanes") or []):
        try:
            a, b = int(lane[0]), int(lane[1])
        except (IndexError, TypeError, ValueError):
            raise EnvError(f"{where}: lane {k} is not [from, to, params]") from None
        if nav:
            out.append((a, b, False))  # nav graphs list each direction separately
        elif _lane_graph(lane) == graph:
            params = lane[2] if len(lane) > 2 and isinstance(lane[2], dict) else {}
            out.append((a, b, bool(_param(params.get("bidirectional", True)))))
    return out


def load_building(path: str | Path, opts: SiteOptions) -> SiteImport:
    """Import one level and navigation graph of a traffic-editor building file."""
    p = Path(path)
    raw = read_yaml(p, "building file")
    if not isinstance(raw, dict) or "levels" not in raw:
        raise EnvError(f"{p}: not a building file (no 'levels')")
    notes: list[str] = []
    levels = raw["levels"]
    level, graph = _pick(str(p), levels, opts, notes)
    lv = levels[level] or {}
    where = f"{p} level {level}"
    rawv = lv.get("vertices") or []
    vs = [_vertex(where, k, v) for k, v in enumerate(rawv)]
    meters = str(raw.get("coordinate_system", "reference_image")) == "cartesian_meters"
    if str(raw.get("coordinate_system", "reference_image")) not in (
        "reference_image",
        "cartesian_meters",
        "legacy",
    ):
        raise EnvError(f"{p}: coordinate_system {raw['coordinate_system']} is not supported")
    s = 1.0 if meters else _level_scale(where, lv, [(x, y) for x, y, _, _ in vs])
    sy = 1.0 if meters else -1.0
    verts = [((x * s, sy * y * s), n, prm) for x, y, n, prm in vs]
    walls = []
    for k, w in enumerate(lv.get("walls") or []):
        try:
            walls.append((verts[int(w[0])][0], verts[int(w[1])][0]))
        except (IndexError, TypeError, ValueError):
            raise EnvError(f"{where}: wall {k} names a vertex that does not exist") from None
    if raw.get("lifts"):
        notes.append(f"lifts are not supported yet ({', '.join(raw['lifts'])} ignored)")
    if lv.get("doors"):
        notes.append(f"{len(lv['doors'])} doors taken as always open")
    notes.append(f"scale {s:.5f} m per pixel" if not meters else "coordinates in metres")
    robot = _robot(opts, notes)
    lanes = _lanes(where, lv, graph, nav=False)
    name = f"{raw.get('name', p.stem)}-{level}-g{graph}"
    return _finish(_assemble(where, name, verts, lanes, walls, robot, notes), opts, notes)


def load_navgraph(path: str | Path, opts: SiteOptions) -> SiteImport:
    """Import one level of a nav-graph YAML written by ``building_map_generator nav``."""
    p = Path(path)
    raw = read_yaml(p, "nav graph")
    notes: list[str] = []
    levels = raw.get("levels") if isinstance(raw, dict) else None
    if not isinstance(levels, dict) or not levels:
        raise EnvError(f"{p}: not a nav graph (no 'levels')")
    if opts.graph is not None:
        notes.append("a nav graph holds one graph: --graph ignored")
    if opts.level is None:
        level = next(iter(levels))
        if len(levels) > 1:
            notes.append(f"levels {', '.join(levels)}: imported {level} (choose with --level)")
    elif opts.level in levels:
        level = opts.level
    else:
        raise EnvError(f"{p}: no level {opts.level!r} (levels: {', '.join(levels)})")
    lv = levels[level] or {}
    where = f"{p} level {level}"
    vs = [_vertex(where, k, v) for k, v in enumerate(lv.get("vertices") or [])]
    verts = [((x, y), n, prm) for x, y, n, prm in vs]
    lanes = _lanes(where, lv, 0, nav=True)
    if not lanes:
        raise EnvError(f"{where}: no lanes")
    robot = _robot(opts, notes)
    name = f"{raw.get('building_name', p.stem)}-{level}"
    return _finish(_assemble(where, name, verts, lanes, [], robot, notes), opts, notes)
