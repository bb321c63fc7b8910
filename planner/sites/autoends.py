"""Choosing endpoints automatically so that the infrastructure stays well-formed.

Greedy over candidate vertices in the caller's order. A set S of endpoints is accepted
when it meets a sufficient condition for well-formedness (two-way roadmaps): the free
graph F (vertices and edges no endpoint blocks; "blocks" as in :mod:`planner.conflicts`)
has one component C that every s in S reaches through elements blocked by s alone. Then
any a, b in S are joined by a -> C -> b using only elements blocked by a or b. A candidate
is added when S plus it still meets the condition. The final set is re-checked by
:func:`planner.wellformed.check_well_formed` by the caller.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from planner.conflicts import blocked_by_points
from planner.environment import Roadmap


def choose_endpoints(
    rm: Roadmap,
    radius: float,
    candidates: Sequence[int],
    max_count: int,
    max_tries: int | None = None,
) -> list[int]:
    """Up to ``max_count`` vertices of ``candidates`` (in order) forming well-formed endpoints."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0 or max_count <= 0:
        return []
    tries = len(cand) if max_tries is None else min(len(cand), max_tries)
    cand = cand[:tries]
    vblk, eblk = blocked_by_points(rm, rm.pos[cand], radius)
    nv, ne = rm.n_vertices, rm.n_edges
    edges = rm.edges
    cnt_v = np.zeros(nv, dtype=np.int64)
    cnt_e = np.zeros(ne, dtype=np.int64)
    who_v: dict[int, set[int]] = {}
    who_e: dict[int, set[int]] = {}
    chosen: list[int] = []
    adj = rm.adj

    def labels() -> np.ndarray:
        ok = (cnt_e == 0) & (cnt_v[edges[:, 0]] == 0) & (cnt_v[edges[:, 1]] == 0)
        e = edges[ok]
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(nv, nv))
        _, lab = connected_components(g, directed=False)
        return np.where(cnt_v == 0, lab, -1)

    def reach(s: int) -> tuple[set[int], set[int]]:
        """(free vertices endpoint ``s`` reaches through what it alone blocks, vertices
        looked at on the way)."""
        mine = {s}
        found: set[int] = set()
        seen = {s}
        touched = {s}
        queue = deque([s])
        while queue:
            x = queue.popleft()
            for y, j in adj[x]:
                touched.add(y)
                if y in seen or not who_e.get(j, set()) <= mine:
                    continue
                if cnt_v[y] == 0:
                    found.add(y)
                elif who_v.get(y, set()) <= mine:
                    seen.add(y)
                    queue.append(y)
        return found, touched

    def apply(i: int, sign: int) -> None:
        s = int(cand[i])
        for v in vblk[i].tolist():
            cnt_v[v] += sign
            (who_v.setdefault(v, set()).add if sign > 0 else who_v[v].discard)(s)
        for j in eblk[i].tolist():
            cnt_e[j] += sign
            (who_e.setdefault(j, set()).add if sign > 0 else who_e[j].discard)(s)

    # per chosen endpoint: the free vertices it reaches and the vertices its search saw;
    # a new endpoint only changes the searches whose seen vertices it blocks
    frontier: dict[int, set[int]] = {}
    seen_by: dict[int, set[int]] = {}
    watch: dict[int, set[int]] = {}  # vertex -> chosen endpoints whose search saw it
    for i in range(len(cand)):
        c = int(cand[i])
        if cnt_v[c] > 0:
            continue  # a chosen endpoint blocks this spot (and vice versa)
        apply(i, +1)
        hit = set(vblk[i].tolist()) | set(edges[eblk[i]].ravel().tolist())
        redo = {s for v in hit for s in watch.get(v, ())}
        new: dict[int, tuple[set[int], set[int]]] = {s: reach(s) for s in redo | {c}}
        lab = labels()
        owners: list[int] = []
        verts: list[int] = []
        for k, s in enumerate([*chosen, c]):
            f = new[s][0] if s in new else frontier[s]
            owners.extend([k] * len(f))
            verts.extend(f)
        ok = False
        if verts:
            o = np.asarray(owners, dtype=np.int64)
            lv = lab[np.asarray(verts, dtype=np.int64)]
            pairs = np.unique(o * (nv + 1) + lv)
            per_label = np.bincount(pairs % (nv + 1))
            ok = bool(per_label.max() == len(chosen) + 1)
        if not ok:
            apply(i, -1)
            continue
        for s, (f, seen) in new.items():
            for v in seen_by.get(s, ()):
                watch[v].discard(s)
            frontier[s], seen_by[s] = f, seen
            for v in seen:
                watch.setdefault(v, set()).add(s)
        chosen.append(c)
        if len(chosen) >= max_count:
            break
    return chosen
