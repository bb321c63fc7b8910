"""The conflict notion: elements, pieces, the cached conflict table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.conflicts import (
    blocked_by_points,
    build_elements,
    conflict_table,
    steps_for,
)
from planner.environment import make_roadmap


def _seg_dist(a, b, c, d, n=400):
    """Brute-force distance between two segments, by dense sampling (test oracle)."""
    s = np.linspace(0, 1, n)
    p = a + (b - a) * s[:, None]
    q = c + (d - c) * s[:, None]
    return float(np.min(np.hypot(*(p[:, None, :] - q[None, :, :]).T)))


def test_steps_per_edge():
    assert steps_for(1.3, 0.65).tolist() == [2]
    assert steps_for(1.31, 0.65).tolist() == [3]
    assert steps_for(math.hypot(1.3, 1.3), 0.65).tolist() == [3]
    assert steps_for(0.01, 0.65).tolist() == [1]
    assert steps_for(100.0, math.inf).tolist() == [1]


def test_pieces_tile_the_edge():
    rm = make_roadmap([(0, 0), (1.3, 0), (1.3, 1.3)], [(0, 1), (1, 2), (0, 2)])
    el = build_elements(rm, 0.65)
    assert el.n == 3 + 2 + 2 + 3
    for j, (u, v) in enumerate(rm.edges.tolist()):
        k = int(el.k[j])
        first, last = el.piece(j, 0, True), el.piece(j, k - 1, True)
        assert np.allclose(el.a[first], rm.pos[u]) and np.allclose(el.b[last], rm.pos[v])
        for i in range(k - 1):
            assert np.allclose(el.b[el.piece(j, i, True)], el.a[el.piece(j, i + 1, True)])
        assert el.piece(j, 0, False) == last


def test_table_matches_brute_force_distances(tmp_path, monkeypatch):
    monkeypatch.setenv("COBRA_CACHE_DIR", str(tmp_path))
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 6, size=(12, 2))
    edges = [(i, j) for i in range(12) for j in range(i + 1, 12) if np.hypot(*(pts[i] - pts[j])) < 2.5]
    rm = make_roadmap([tuple(p) for p in pts], edges)
    radius = 0.3
    table = conflict_table(rm, radius, 0.65)
    el = table.elements
    for x in range(el.n):
        row = set(table.row(x).tolist())
        for y in range(el.n):
            d = _seg_dist(el.a[x], el.b[x], el.a[y], el.b[y])
            if d < 2 * radius - 0.01:
                assert y in row, (x, y, d)
            if d > 2 * radius + 0.01:
                assert y not in row, (x, y, d)
    # cached copy loads memory-mapped and equal
    again = conflict_table(rm, radius, 0.65)
    assert isinstance(again.indices, np.memmap)
    assert np.array_equal(np.asarray(again.indices), table.indices)


def test_blocked_by_points():
    rm = make_roadmap([(0, 0), (2, 0), (4, 0), (2, 3)], [(0, 1), (1, 2), (1, 3)])
    verts, edges = blocked_by_points(rm, np.array([[2.0, 0.5], [4.0, 3.0]]), 0.5)
    assert sorted(verts[0].tolist()) == [1]
    assert sorted(rm.edges[e].tolist() for e in edges[0]) == [[0, 1], [1, 2], [1, 3]]
    assert verts[1].tolist() == [] and edges[1].tolist() == []


@pytest.mark.parametrize("radius", [0.25, 0.5])
def test_symmetric(radius, tmp_path, monkeypatch):
    monkeypatch.setenv("COBRA_CACHE_DIR", str(tmp_path))
    rm = make_roadmap([(0, 0), (1, 0), (2, 0), (1, 1)], [(0, 1), (1, 2), (1, 3), (0, 3)])
    t = conflict_table(rm, radius, 0.4, use_cache=False)
    pairs = {(x, int(y)) for x in range(t.elements.n) for y in t.row(x)}
    assert all((y, x) in pairs for x, y in pairs)
    assert all((x, x) in pairs for x in range(t.elements.n))
