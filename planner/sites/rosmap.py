"""ROS ``map_server`` occupancy maps (``map.yaml`` + PGM image) as environments.

YAML keys read: ``image`` (path relative to the YAML), ``resolution`` (m per pixel),
``origin`` [x, y, yaw] (the lower-left pixel's corner in metres; a yaw is ignored, as
map_server and most of ROS ignore it), ``negate``, ``occupied_thresh``, ``free_thresh``;
``mode`` is taken as trinary. A pixel of value v (maxval m) has occupancy
p = (m - v) / m (p = v / m when ``negate``); p > occupied_thresh is occupied, p <
free_thresh free, anything between unknown, which is treated as occupied.

The free pixels are merged into polygons; the largest connected free region is the
workspace (its outline the boundary, its holes the obstacles); the roadmap comes from
:func:`planner.roadmap_build.build_grid_roadmap` over the free space inflated by the body
radius (the generator of the built-in sites). Endpoints: a YAML of
named poses in metres (map frame) or chosen automatically.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from planner.environment import EnvError, Environment, RobotSpec
from planner.sites.autoends import choose_endpoints
from planner.sites.common import (
    SiteImport,
    SiteOptions,
    blocked_rectangles,
    read_named_points,
    read_yaml,
)


def read_pgm(path: str | Path) -> tuple[np.ndarray, int]:
    """A PGM image (P2 or P5, 8 or 16 bit) as an (H, W) array, row 0 = top, and its maxval."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise EnvError(f"{p}: no such file") from None
    except OSError as exc:
        raise EnvError(f"{p}: cannot read ({exc})") from None
    magic = data[:2]
    if magic not in (b"P2", b"P5"):
        raise EnvError(f"{p}: not a PGM image (starts with {magic!r}, expected P5 or P2)")
    fields: list[int] = []
    k = 2
    while len(fields) < 3:
        while k < len(data) and data[k : k + 1].isspace():
            k += 1
        if k < len(data) and data[k : k + 1] == b"#":
            while k < len(data) and data[k : k + 1] not in (b"\n", b"\r"):
                k += 1
            continue
        j = k
        while j < len(data) and data[j : j + 1].isdigit():
            j += 1
        if j == k:
            raise EnvError(f"{p}: PGM header is incomplete (needs width, height, maxval)")
        fields.append(int(data[k:j]))
        k = j
    w, h, maxval = fields
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise EnvError(f"{p}: PGM header has a bad size or maxval ({w} x {h}, {maxval})")
    if magic == b"P5":
        body = data[k + 1 :]
        depth = 1 if maxval < 256 else 2
        want = w * h * depth
        if len(body) != want:
            raise EnvError(
                f"{p}: PGM header says {w} x {h} pixels ({want} bytes) but the data has "
                f"{len(body)} bytes"
            )
        img = np.frombuffer(body, dtype=np.uint8 if depth == 1 else ">u2").reshape(h, w)
    else:
        vals = data[k:].split()
        if len(vals) != w * h:
            raise EnvError(f"{p}: PGM header says {w} x {h} pixels but there are {len(vals)}")
        img = np.array([int(v) for v in vals], dtype=np.int64).reshape(h, w)
    return img.astype(np.int64), maxval


def _num(meta: dict[str, Any], key: str, where: Path, default: float | None = None) -> float:
    v = meta.get(key, default)
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise EnvError(f"{where}: '{key}' must be a number (got {v!r})") from None
    if not math.isfinite(x):
        raise EnvError(f"{where}: '{key}' must be finite")
    return x


def read_occupancy(path: str | Path) -> tuple[np.ndarray, float, tuple[float, float], list[str]]:
    """(free mask with row 0 = south, resolution, origin (x, y), notes) of a map YAML."""
    p = Path(path)
    meta = read_yaml(p, "map YAML")
    if not isinstance(meta, dict) or "image" not in meta:
        raise EnvError(f"{p}: not a map_server YAML (needs 'image', 'resolution', 'origin')")
    if "resolution" not in meta:
        raise EnvError(f"{p}: 'resolution' is missing")
    res = _num(meta, "resolution", p)
    if res <= 0:
        raise EnvError(f"{p}: resolution must be positive, got {res:g}")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) in (2, 3)):
        raise EnvError(f"{p}: origin must be [x, y, yaw]")
    ox, oy = _num({"o": origin[0]}, "o", p), _num({"o": origin[1]}, "o", p)
    notes = []
    if len(origin) == 3 and float(origin[2]) != 0.0:
        notes.append(f"origin yaw {float(origin[2]):g} ignored (as map_server does)")
    occ = _num(meta, "occupied_thresh", p, 0.65)
    free_th = _num(meta, "free_thresh", p, 0.196)
    if not 0 <= free_th <= occ <= 1:
        raise EnvError(f"{p}: need 0 <= free_thresh <= occupied_thresh <= 1")
    negate = bool(meta.get("negate", 0))
    image = p.parent / str(meta["image"])
    if not image.exists():
        raise EnvError(f"{p}: image {meta['image']} does not exist (looked at {image})")
    img, maxval = read_pgm(image)
    prob = img / maxval if negate else (maxval - img) / maxval
    free = prob < free_th
    unknown = int(((prob >= free_th) & (prob <= occ)).sum())
    if unknown:
        notes.append(f"{unknown} unknown pixels treated as occupied")
    if not free.any():
        raise EnvError(f"{p}: the map has no free pixel")
    return free[::-1].copy(), res, (ox, oy), notes


def load_rosmap(path: str | Path, opts: SiteOptions) -> SiteImport:
    """Import a map_server map as an environment (see the module docstring)."""
    import shapely
    from shapely.geometry import Polygon

    from planner.roadmap_build import build_grid_roadmap

    p = Path(path)
    free, res, (ox, oy), notes = read_occupancy(p)
    h, w = free.shape
    radius = opts.radius if opts.radius is not None else 0.5
    if not radius > 0:
        raise EnvError(f"{p}: radius must be positive")
    spacing = opts.spacing or max(1.3, 2.6 * radius)
    # the free pixels as polygons; the largest connected region is the workspace, its
    # holes the obstacles (islands of free space cut off from it are left out)
    rects = blocked_rectangles(free, res, (ox, oy))
    parts = shapely.get_parts(shapely.union_all([Polygon(r) for r in rects])).tolist()
    main = max(parts, key=lambda g: g.area)
    if len(parts) > 1:
        notes.append(f"{len(parts) - 1} free regions cut off from the largest one are left out")
    boundary = [(float(x), float(y)) for x, y in shapely.get_coordinates(main.exterior)[:-1]]
    obstacles = [
        [(float(x), float(y)) for x, y in shapely.get_coordinates(ring)[:-1]]
        for ring in main.interiors
    ]
    given = read_named_points(opts.endpoints) if opts.endpoints not in (None, "auto") else {}
    try:
        rm = build_grid_roadmap(boundary, obstacles, radius, spacing, list(given.values()))
    except EnvError as exc:
        msg = str(exc)
        for i, name in enumerate(given):  # name the pose instead of its index
            msg = msg.replace(f"extra point {i} ", f"endpoint {name} ", 1)
        raise EnvError(f"{p}: {msg}") from None
    notes.append(f"{w} x {h} pixels of {res:g} m; roadmap spacing {spacing:g} m")
    if given:
        endpoints = {name: i for i, name in enumerate(given)}
    else:
        deg = np.array([len(a) for a in rm.adj])
        order = np.argsort(deg, kind="stable")
        chosen = choose_endpoints(rm, radius, order.tolist(), opts.max_endpoints)
        endpoints = {f"E{k}": v for k, v in enumerate(chosen)}
        notes.append(f"endpoints chosen automatically: {len(chosen)} (max {opts.max_endpoints})")
    env = Environment(
        name=p.stem,
        boundary=boundary,
        obstacles=obstacles,
        roadmap=rm,
        endpoints=endpoints,
        robot=RobotSpec(radius=radius, vmax=opts.vmax or 1.0),
        source=str(p),
    )
    env.validate()
    return SiteImport(env, notes)
