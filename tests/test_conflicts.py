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


def test_pieces_tile_the_edge_both_ways():
    rm = make_roadmap([(0, 0), (1.3, 0), (1.3, 1.3)], [(0, 1), (1, 2), (0, 2)])
    el = build_elements(rm, 0.65)
    assert el.n == 3 + 2 * (2 + 2 + 3)
    for j, (u, v) in enumerate(rm.edges.tolist()):
        k = int(el.k[j])
        for fwd, (src, dst) in ((True, (u, v)), (False, (v, u))):
            ids = [el.piece(j, i, fwd) for i in range(k)]
            assert np.allclose(el.a[ids[0]], rm.pos[src]) and np.allclose(
                el.b[ids[-1]], rm.pos[dst]
            )
            for x, y in zip(ids, ids[1:], strict=False):
                assert np.allclose(el.b[x], el.a[y])
            assert all(el.edge_of[x] == j for x in ids)
    assert set(el.edge_of[:3].tolist()) == {-1}


def _sync_oracle(a1, b1, a2, b2, n=2001):
    """Brute-force distance of two bodies moving over the same interval (test oracle)."""
    s = np.linspace(0, 1, n)[:, None]
    d = (a1 + (b1 - a1) * s) - (a2 + (b2 - a2) * s)
    return float(np.min(np.hypot(d[:, 0], d[:, 1])))


def test_table_matches_brute_force_distances(tmp_path, monkeypatch):
    monkeypatch.setenv("COBRA_CACHE_DIR", str(tmp_path))
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 6, size=(12, 2))
    edges = [
        (i, j) for i in range(12) for j in range(i + 1, 12) if np.hypot(*(pts[i] - pts[j])) < 2.5
    ]
    rm = make_roadmap([tuple(p) for p in pts], edges)
    radius = 0.3
    table = conflict_table(rm, radius, 0.65)
    el = table.elements
    for x in range(el.n):
        row = set(table.row(x).tolist())
        for y in range(el.n):
            d = _sync_oracle(el.a[x], el.b[x], el.a[y], el.b[y])
            if d < 2 * radius - 0.01:
                assert y in row, (x, y, d)
            if d > 2 * radius + 0.01:
                assert y not in row, (x, y, d)
    # cached copy loads memory-mapped and equal
    again = conflict_table(rm, radius, 0.65)
    assert isinstance(again.indices, np.memmap)
    assert np.array_equal(np.asarray(again.indices), table.indices)


def test_following_is_not_a_conflict_but_swapping_is():
    # a straight lane; two bodies 1.2 m apart (> 2r = 1.0) moving the same way are fine,
    # moving towards each other they are not
    rm = make_roadmap([(0.0, 0.0), (1.2, 0.0), (2.4, 0.0)], [(0, 1), (1, 2)])
    t = conflict_table(rm, 0.5, 1.2, use_cache=False)
    el = t.elements
    first = el.piece(0, 0, True)  # 0 -> 1
    second = el.piece(1, 0, True)  # 1 -> 2
    back = el.piece(1, 0, False)  # 2 -> 1
    assert second not in set(t.row(first).tolist())
    assert back in set(t.row(first).tolist())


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


def test_table_is_the_same_in_small_batches(monkeypatch):
    """Built in batches of 7 query elements (many batches, rows split across none), the
    table equals the one-batch build, and every row is sorted and symmetric."""
    from planner import conflicts

    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 8, size=(16, 2))
    edges = [
        (i, j) for i in range(16) for j in range(i + 1, 16) if np.hypot(*(pts[i] - pts[j])) < 2.5
    ]
    rm = make_roadmap([tuple(p) for p in pts], edges)
    one = conflict_table(rm, 0.3, 0.65, use_cache=False)
    monkeypatch.setattr(conflicts, "_BATCH", 7)
    many = conflict_table(rm, 0.3, 0.65, use_cache=False)
    assert one.elements.n > 7 * 20
    assert np.array_equal(one.indptr, many.indptr)
    assert np.array_equal(one.indices, many.indices)
    pairs = set()
    for x in range(many.elements.n):
        row = many.row(x).tolist()
        assert row == sorted(set(row))
        pairs.update((x, y) for y in row)
    assert all((y, x) in pairs for x, y in pairs)
