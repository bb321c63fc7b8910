"""MovingAI grid maps (``.map``, the MAPF benchmark format) as environments.

Format: ``type octile``, ``height H``, ``width W``, ``map``, then H rows of W characters;
``.`` and ``G`` are passable, ``@ O T S W`` blocked (swamp and water too). Row 0 is the
north row. With c = ``cell`` metres per cell, cell (row i, column j) has its centre at
x = (j + 1/2) c, y = (H - 1 - i + 1/2) c (north up). Roadmap: one vertex ``x{j}y{i}`` per
passable cell, edges to the 4 or 8 neighbours; a diagonal only when both cells beside it
are passable (no corner cutting). Blocked cells become rectangle obstacles. Endpoints:
a YAML of named cells ``{name: [column, row]}`` or chosen automatically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.environment import EnvError, Environment, Roadmap, RobotSpec
from planner.sites.autoends import choose_endpoints
from planner.sites.common import SiteImport, SiteOptions, blocked_rectangles, read_named_points

PASSABLE = frozenset(".G")
BLOCKED = frozenset("@OTSW")


def read_map(path: str | Path) -> np.ndarray:
    """The passable-cell mask (H x W, row 0 = north) of a MovingAI map file."""
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except FileNotFoundError:
        raise EnvError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise EnvError(f"{p}: cannot read ({exc})") from None
    head: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip().lower() != "map":
        parts = lines[k].split()
        if parts:
            head[parts[0].lower()] = parts[1] if len(parts) > 1 else ""
        k += 1
    if k == len(lines):
        raise EnvError(f"{p}: not a MovingAI map (no 'map' line)")
    try:
        h, w = int(head["height"]), int(head["width"])
    except (KeyError, ValueError):
        raise EnvError(f"{p}: the header needs 'height H' and 'width W'") from None
    rows = [ln.rstrip("\r\n") for ln in lines[k + 1 :]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise EnvError(f"{p}: header says height {h} but there are {len(rows)} rows")
    mask = np.zeros((h, w), dtype=bool)
    for i, row in enumerate(rows):
        if len(row) != w:
            raise EnvError(f"{p}: row {i} has {len(row)} cells, header says width {w}")
        bad = set(row) - PASSABLE - BLOCKED
        if bad:
            raise EnvError(f"{p}: row {i} has unknown cell character {sorted(bad)[0]!r}")
        mask[i] = [ch in PASSABLE for ch in row]
    if not mask.any():
        raise EnvError(f"{p}: no passable cell")
    return mask


def grid_edges(mask: np.ndarray, connect: int) -> np.ndarray:
    """Edges between passable cells (flat ids i*W + j), 4- or 8-connected, no corner cuts."""
    h, w = mask.shape
    ids = np.arange(h * w).reshape(h, w)
    out = []
    # right and down neighbours
    out.append(
        np.stack(
            [ids[:, :-1][mask[:, :-1] & mask[:, 1:]], ids[:, 1:][mask[:, :-1] & mask[:, 1:]]], 1
        )
    )
    out.append(np.stack([ids[:-1][mask[:-1] & mask[1:]], ids[1:][mask[:-1] & mask[1:]]], 1))
    if connect == 8:
        a, b, c, d = mask[:-1, :-1], mask[:-1, 1:], mask[1:, :-1], mask[1:, 1:]
        full = a & b & c & d
        out.append(np.stack([ids[:-1, :-1][full], ids[1:, 1:][full]], 1))
        out.append(np.stack([ids[:-1, 1:][full], ids[1:, :-1][full]], 1))
    return np.concatenate(out).astype(np.int64)


def load_movingai(path: str | Path, opts: SiteOptions) -> SiteImport:
    """Import a MovingAI ``.map`` grid as an environment (see the module docstring)."""
    p = Path(path)
    mask = read_map(p)
    c = opts.cell
    if not c > 0:
        raise EnvError(f"{p}: cell size must be positive, got {c}")
    if opts.connect not in (4, 8):
        raise EnvError(f"{p}: connect must be 4 or 8, got {opts.connect}")
    radius = opts.radius if opts.radius is not None else 0.4 * c
    if not 0 < radius < 0.5 * c:
        raise EnvError(f"{p}: radius {radius:g} m does not fit a {c:g} m cell (needs < {c / 2:g})")
    h, w = mask.shape
    flat = np.flatnonzero(mask.ravel())
    new_id = -np.ones(h * w, dtype=np.int64)
    new_id[flat] = np.arange(len(flat))
    rows, cols = np.divmod(flat, w)
    pos = np.column_stack([(cols + 0.5) * c, (h - 1 - rows + 0.5) * c])
    names = [f"x{j}y{i}" for i, j in zip(rows.tolist(), cols.tolist(), strict=True)]
    e = new_id[grid_edges(mask, opts.connect)]
    rm = Roadmap(names, pos, [(int(u), int(v)) for u, v in e.tolist()])
    notes = [f"{h} x {w} cells of {c:g} m, {len(flat)} passable, {opts.connect}-connected"]
    endpoints: dict[str, int]
    if opts.endpoints in (None, "auto"):
        deg = np.array([len(a) for a in rm.adj])
        # spots beside walls first (they block the fewest lanes), spread by a fixed shuffle
        order = np.random.default_rng(0).permutation(rm.n_vertices)
        order = order[np.argsort(deg[order], kind="stable")]
        order = order[deg[order] > 0]
        chosen = choose_endpoints(rm, radius, order.tolist(), opts.max_endpoints)
        endpoints = {rm.names[v]: v for v in chosen}
        notes.append(f"endpoints chosen automatically: {len(chosen)} (max {opts.max_endpoints})")
    else:
        endpoints = {}
        for name, (x, y) in read_named_points(opts.endpoints).items():
            j, i = int(round(x)), int(round(y))
            if not (0 <= i < h and 0 <= j < w) or not mask[i, j]:
                raise EnvError(
                    f"{opts.endpoints}: endpoint {name} ({j}, {i}) is not a passable cell"
                )
            endpoints[name] = int(new_id[i * w + j])
    blocked = ~mask[::-1]  # row 0 = south for the rectangles
    env = Environment(
        name=p.stem,
        boundary=[(0.0, 0.0), (w * c, 0.0), (w * c, h * c), (0.0, h * c)],
        obstacles=blocked_rectangles(blocked, c, (0.0, 0.0)),
        roadmap=rm,
        endpoints=endpoints,
        robot=RobotSpec(radius=radius, vmax=opts.vmax or 1.0),
        source=str(p),
    )
    env.validate()
    return SiteImport(env, notes)
