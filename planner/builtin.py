"""Built-in environments, generated here, modelled on the three sites of the COBRA evaluation.

* ``hall``: an empty 48 m x 22 m hall with two pillars; endpoints all along the walls and
  at the pillar faces (108).
* ``office``: a 65 m x 17 m office floor: a 3.8 m corridor with ten rooms on each side,
  1.3-2 m doors, a desk in every room; endpoints at the back of the rooms and along both
  sides of the corridor (75).
* ``warehouse``: 46 m x 40 m: 7 long shelf rows with 3.8 m aisles, endpoints along the
  shelf faces, and a column of 15 loading-dock bays in the west wall (127).
* ``warehouse-xl``: the warehouse grown 4x (92 m x 80 m): 2 x 2 shelf blocks, docks in the
  west and east walls (508 endpoints), for 200-robot benchmarks.
* ``warehouse-xxl``: 3 x 4 shelf blocks (135 m x 161 m), docks in the west and east walls
  (1466 endpoints), for 1000-robot benchmarks.

The roadmaps come from :func:`planner.roadmap_build.build_grid_roadmap` with the COBRA
grid (1.3 m), anchored so that endpoints sit on grid vertices 0.6 m from walls and shelves.
Every site is a well-formed infrastructure for the default body (r = 0.5 m): endpoints
stand in rows with a free lane 1.3 m away (a parked body blocks what is within 2r = 1 m),
doors lie on grid columns two columns from any corridor endpoint, and dock endpoints sit
in 1.1 m deep bays off the dock lane. Generated environments are cached per process
(treat them as read-only) and per host: :func:`builtin` writes each site once as project
JSON to ``<cache>/env/`` (keyed by the generator's source code) and later loads that file,
which spares every agent process the roadmap build and the geometry library.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from functools import cache
from pathlib import Path

from planner.environment import RADIUS, VMAX, EnvError, Environment, Point, RobotSpec

#: Grid spacing of the COBRA evaluation (m).
SPACING = 1.3
#: Distance (m) from a wall or shelf face to the first grid row / endpoint row.
MARGIN = 0.6
#: The default body: r = 0.5 m, v_max = 1 m/s.
ROBOT = RobotSpec(radius=RADIUS, vmax=VMAX)

Poly = list[Point]


def _rect(x0: float, y0: float, x1: float, y1: float) -> Poly:
    """An axis-aligned rectangle, counter-clockwise."""
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _g(i: int) -> float:
    """Coordinate (m) of grid line ``i`` (the grid is anchored at MARGIN, MARGIN)."""
    return round(MARGIN + SPACING * i, 9)


def _make(
    name: str,
    boundary: Poly,
    obstacles: list[Poly],
    endpoints: list[Point],
    origin: Point = (MARGIN, MARGIN),
) -> Environment:
    """Build the roadmap and wrap everything as ``builtin:<name>``; endpoints are E0, E1, …"""
    from planner.roadmap_build import build_grid_roadmap  # (needs shapely: only when building)

    rm = build_grid_roadmap(boundary, obstacles, ROBOT.radius, SPACING, endpoints, origin=origin)
    env = Environment(
        name=name,
        boundary=boundary,
        obstacles=obstacles,
        roadmap=rm,
        endpoints={f"E{i}": i for i in range(len(endpoints))},
        robot=ROBOT,
        source=f"builtin:{name}",
    )
    env.validate()
    return env


@cache
def hall() -> Environment:
    """An empty 48 m x 22 m hall, two pillars; endpoints along the walls and at the pillars."""
    nx, ny = 37, 17
    w, h = _g(nx - 1) + MARGIN, _g(ny - 1) + MARGIN
    # the ring of grid vertices along the walls, without the four corners (a body parked in
    # a corner would be walled in by its two neighbours)
    ring = [(i, 0) for i in range(1, nx - 1)] + [(nx - 1, j) for j in range(1, ny - 1)]
    ring += [(i, ny - 1) for i in range(nx - 2, 0, -1)] + [(0, j) for j in range(ny - 2, 0, -1)]
    ends = [(_g(i), _g(j)) for i, j in ring]
    obstacles: list[Poly] = []
    for ci, cj in ((12, 8), (24, 8)):
        x, y = _g(ci), _g(cj)
        obstacles.append(_rect(x - 0.4, y - 0.4, x + 0.4, y + 0.4))
        ends += [(_g(ci + di), _g(cj + dj)) for di, dj in ((0, -1), (1, 0), (0, 1), (-1, 0))]
    return _make("hall", _rect(0.0, 0.0, w, h), obstacles, ends)


#: Door widths (m) of the ten rooms on the south side (the north side uses them reversed).
_DOORS = (1.3, 1.5, 2.0, 1.4, 1.8, 1.6, 1.3, 1.9, 1.5, 1.7)


@cache
def office() -> Environment:
    """A 65 m x 17 m office floor: corridor, 2 x 10 rooms with 1.3-2 m doors and desks."""
    rooms, cols, t = 10, 5, 0.15  # rooms per side, grid columns per room, wall thickness
    w, h = rooms * cols * SPACING, 17.0
    s_face, n_face = _g(5) - MARGIN, _g(7) + MARGIN  # corridor faces of the two walls
    walls = {"s": (s_face - t, s_face), "n": (n_face, n_face + t)}
    obstacles: list[Poly] = []
    ends_rooms: list[Point] = []
    for side, widths in (("s", _DOORS), ("n", _DOORS[::-1])):
        y0, y1 = walls[side]
        x = 0.0
        for k in range(rooms):
            xd, half = _g(cols * k + 2), widths[k] / 2
            obstacles.append(_rect(x, y0, xd - half, y1))
            x = xd + half
        obstacles.append(_rect(x, y0, w, y1))
        ry0, ry1 = (0.0, y0) if side == "s" else (y1, h)
        for k in range(1, rooms):
            xp = k * cols * SPACING
            obstacles.append(_rect(xp - t / 2, ry0, xp + t / 2, ry1))
        desk_row, back_row = (2, 0) if side == "s" else (10, 12)
        for k in range(rooms):
            xd, yd = _g(cols * k + 2), _g(desk_row)
            obstacles.append(_rect(xd - 0.7, yd - 0.4, xd + 0.7, yd + 0.4))
            ends_rooms += [(_g(cols * k + 1), _g(back_row)), (_g(cols * k + 3), _g(back_row))]
    n_cols = rooms * cols
    ends_corr = [(_g(i), _g(5)) for i in range(n_cols) if i % cols in (0, cols - 1)]
    ends_corr += [
        (_g(i), _g(7)) for i in range(n_cols) if i % cols == cols - 1 or i % (2 * cols) == 0
    ]
    return _make("office", _rect(0.0, 0.0, w, h), obstacles, ends_rooms + ends_corr)


def _warehouse(name: str, blocks_x: int, blocks_y: int) -> Environment:
    """``blocks_x`` x ``blocks_y`` blocks of 7 shelf rows, with dock bays.

    Blocks stand 33 grid columns (42.9 m) apart in x and 31 grid rows (40.3 m) in y; an odd
    block lists its picking places east to west (the mirror of its west neighbour, which it
    equals in position). Docks line the west wall, and the east wall when ``blocks_x`` > 1.
    Laid out with the west wall at x = 0 and shifted east by the bay depth at the end.
    """
    rows, shelf_d = 7, 1.4  # shelf rows per block, shelf depth (m)
    bay_w, bay_d = 1.4, 1.1  # dock bay width and depth (m)
    block_rows, block_cols = 31, 33  # grid rows / columns from one block to the next
    w = 45.0 if blocks_x == 1 else _g(35 + block_cols * (blocks_x - 1)) + MARGIN
    h = 40.0 + (blocks_y - 1) * block_rows * SPACING
    shelf_cols = range(5, 31)  # grid columns in front of a shelf (x 7.1 … 39.6), block 0
    pick = list(range(7, 29, 3))  # grid columns of the 8 picking places along a shelf face

    obstacles: list[Poly] = []
    ends: list[Point] = []
    for by in range(blocks_y):
        for k in range(rows):
            y0 = _g(2 + 4 * k + block_rows * by) + MARGIN
            y1 = round(y0 + shelf_d, 9)
            for bx in range(blocks_x):
                dc = block_cols * bx
                xa = _g(shelf_cols[0] - 1 + dc) + MARGIN
                xb = _g(shelf_cols[-1] + 1 + dc) - MARGIN
                cols = pick if bx % 2 == 0 else pick[::-1]
                obstacles.append(_rect(xa, y0, xb, y1))
                for c in cols:
                    x = _g(c + dc)
                    ends += [(x, round(y0 - MARGIN, 9)), (x, round(y1 + MARGIN, 9))]
    bays = [_g(j) for j in range(1, 1000, 2) if _g(j) + bay_w / 2 <= h - 0.3]
    ends += [(MARGIN - bay_d, y) for y in bays]
    if blocks_x > 1:
        ends += [(round(w + bay_d - MARGIN, 9), y) for y in bays]
    # boundary, counter-clockwise, with the bays as notches in the west (and east) wall
    bnd: Poly = [(0.0, 0.0), (w, 0.0)]
    if blocks_x > 1:
        for y in bays:
            b0, b1 = round(y - bay_w / 2, 9), round(y + bay_w / 2, 9)
            bnd += [(w, b0), (w + bay_d, b0), (w + bay_d, b1), (w, b1)]
    bnd += [(w, h), (0.0, h)]
    for y in reversed(bays):
        b0, b1 = round(y - bay_w / 2, 9), round(y + bay_w / 2, 9)
        bnd += [(0.0, b1), (-bay_d, b1), (-bay_d, b0), (0.0, b0)]

    def east(poly: list[Point]) -> Poly:
        return [(round(x + bay_d, 9), y) for x, y in poly]

    return _make(
        name, east(bnd), [east(ob) for ob in obstacles], east(ends), (MARGIN + bay_d, MARGIN)
    )


@cache
def warehouse() -> Environment:
    """A 46 m x 40 m warehouse: 7 shelf rows, picking endpoints, 15 loading-dock bays."""
    return _warehouse("warehouse", 1, 1)


@cache
def warehouse_xl() -> Environment:
    """The warehouse grown 4x (92 m x 80 m): 28 shelf rows, docks on two sides."""
    return _warehouse("warehouse-xl", 2, 2)


@cache
def warehouse_xxl() -> Environment:
    """3 x 4 warehouse blocks (135 m x 161 m): 84 shelf rows, docks on two sides."""
    return _warehouse("warehouse-xxl", 3, 4)


#: The built-in environments by name; each call returns the cached instance.
BUILTIN: dict[str, Callable[[], Environment]] = {
    "hall": hall,
    "office": office,
    "warehouse": warehouse,
    "warehouse-xl": warehouse_xl,
    "warehouse-xxl": warehouse_xxl,
}


def builtin(name: str) -> Environment:
    """The built-in environment ``name``; :class:`EnvError` listing the known names if unknown."""
    try:
        factory = BUILTIN[name]
    except KeyError:
        known = ", ".join(BUILTIN)
        raise EnvError(f"unknown built-in environment {name!r} (known: {known})") from None
    return _host_cached(name, factory)


def cache_file(name: str) -> Path:
    """Where the host cache keeps built-in ``name`` (the key changes with the generator)."""
    from planner.conflicts import cache_dir

    here = Path(__file__).resolve().parent
    h = hashlib.sha256(name.encode())
    for part in ("builtin.py", "roadmap_build.py", "environment.py", "envfile.py"):
        h.update((here / part).read_bytes())
    return cache_dir() / "env" / f"{name}-{h.hexdigest()[:16]}.json"


@cache
def _host_cached(name: str, factory: Callable[[], Environment]) -> Environment:
    from planner.envfile import load_env_json, save_env_json

    path = cache_file(name)
    if path.exists():
        try:
            return load_env_json(path, source=f"builtin:{name}", trusted=True)
        except EnvError:
            pass  # damaged: build it again
    env = factory()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        save_env_json(env, tmp)
        os.replace(tmp, path)  # atomic: concurrent agents see all of it or nothing
        for old in path.parent.glob(f"{name}-*.json"):
            if old != path:
                old.unlink(missing_ok=True)  # written by an older generator
    except OSError:
        pass  # no writable cache: build it each time
    return env
