"""Built-in environments: collision-free roadmaps, well-formedness, sizes and counts."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
import shapely

from planner import builtin as b
from planner.builtin import BUILTIN, builtin
from planner.environment import EnvError
from planner.wellformed import check_well_formed

NAMES = ["hall", "office", "warehouse", "warehouse-xl"]

#: name: (width range, height range, endpoint range)
EXPECTED = {
    "hall": ((45, 51), (20, 24), (100, 120)),
    "office": ((62, 68), (15, 19), (65, 85)),
    "warehouse": ((42, 48), (37, 43), (115, 145)),
    "warehouse-xl": ((85, 95), (75, 85), (460, 580)),
}


def test_the_sites_are_built_in():
    assert sorted(BUILTIN) == sorted([*NAMES, "warehouse-xxl"])


def _assert_edges_collision_free(env) -> None:
    r = env.robot.radius
    free = env.free_space()
    walls = free.boundary
    rm = env.roadmap
    lines = shapely.linestrings(rm.pos[rm.edges])
    capsules = shapely.buffer(lines, r)
    inside = shapely.covers(free.buffer(1e-9), capsules)
    assert inside.all(), (
        f"{(~inside).sum()} edges leave the free space, e.g. {rm.edges[~inside][:3]}"
    )
    assert shapely.distance(lines, walls).min() >= r - 1e-9
    assert shapely.distance(shapely.points(rm.pos), walls).min() >= r - 1e-9
    assert rm.lengths.max() <= 1.5 * 1.3 + 1e-9
    assert nx.is_connected(rm.graph())


@pytest.mark.parametrize("name", NAMES)
def test_every_edge_is_collision_free(name):
    _assert_edges_collision_free(builtin(name))


@pytest.mark.parametrize("name", NAMES)
def test_is_well_formed(name):
    rep = check_well_formed(builtin(name))
    assert rep.connected
    assert rep.well_formed, rep.failures[:5]


@pytest.mark.parametrize("name", NAMES)
def test_size_counts_names_and_source(name):
    env = builtin(name)
    env.validate()
    (w0, w1), (h0, h1), (e0, e1) = EXPECTED[name]
    b = np.asarray(env.boundary)
    w, h = b.max(axis=0) - b.min(axis=0)
    assert w0 <= w <= w1 and h0 <= h <= h1, (w, h)
    assert e0 <= len(env.endpoints) <= e1
    assert env.endpoint_names == [f"E{i}" for i in range(len(env.endpoints))]
    assert env.source == f"builtin:{name}" and env.name == name
    assert env.robot.radius == 0.5 and env.robot.vmax == 1.0
    # endpoints are distinct roadmap vertices at least 2r apart (no overlapping parked bodies)
    pos = env.roadmap.pos[list(env.endpoints.values())]
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 2 * env.robot.radius


def test_xl_is_four_warehouses():
    small, big = builtin("warehouse"), builtin("warehouse-xl")
    assert len(big.obstacles) == 4 * len(small.obstacles) == 28
    assert len(big.endpoints) == 4 * len(small.endpoints)


def test_the_generator_tiles_blocks_by_translation():
    """A small instance of the generator behind warehouse-xxl (3 x 1 blocks): each block
    is block 0 moved 33 grid columns (42.9 m) east, every block has the same picking
    places, docks line both walls, and the site is collision-free and well-formed."""
    one, three = b._warehouse("w1", 1, 1), b._warehouse("w3", 3, 1)
    _assert_edges_collision_free(three)
    rep = check_well_formed(three)
    assert rep.connected and rep.well_formed, rep.failures[:5]
    shelves = [np.asarray(ob) for ob in three.obstacles]
    assert len(shelves) == 3 * len(one.obstacles) == 21
    pitch = 33 * b.SPACING
    for k in range(7):  # per shelf row: blocks 0, 1, 2 in order
        row = shelves[3 * k : 3 * k + 3]
        for bx in (1, 2):
            assert np.allclose(row[bx], row[0] + [bx * pitch, 0.0])
    pos = three.roadmap.pos[list(three.endpoints.values())]
    docks = pos[:, 0] < b.MARGIN + 1e-9
    east = pos[:, 0] > pos[:, 0].max() - 1e-9
    assert docks.sum() == east.sum() == 15  # the same bays in the west and east walls
    picks = pos[~docks & ~east]
    assert len(picks) == 3 * 112
    rel = picks[:, 0] - picks[:, 0].min()
    base = picks[rel < 30]
    assert len(base) == 112
    for bx in (1, 2):  # the same picking places in every block
        a = picks[(rel >= bx * pitch - 1e-6) & (rel < bx * pitch + 30)]
        moved = np.unique(np.round(base + [bx * pitch, 0.0], 6), axis=0)
        assert np.array_equal(np.unique(np.round(a, 6), axis=0), moved)


def test_xxl_is_a_thousand_robot_site():
    """warehouse-xxl: 3 x 4 blocks, >= 1200 endpoints 2r apart (its well-formedness check
    takes ~12 s, so CI checks the generator on a small instance above instead)."""
    env = builtin("warehouse-xxl")
    env.validate()
    small = builtin("warehouse")
    assert len(env.obstacles) == 12 * len(small.obstacles) == 84
    b0 = np.asarray(env.boundary)
    w, h = b0.max(axis=0) - b0.min(axis=0)
    assert 130 <= w <= 140 and 155 <= h <= 165, (w, h)
    assert len(env.endpoints) >= 1200
    assert env.endpoint_names == [f"E{i}" for i in range(len(env.endpoints))]
    assert env.source == "builtin:warehouse-xxl"
    pos = env.roadmap.pos[list(env.endpoints.values())]
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 2 * env.robot.radius
    assert nx.is_connected(env.roadmap.graph())


def test_hall_endpoints_are_along_the_walls():
    env = builtin("hall")
    pos = env.roadmap.pos[list(env.endpoints.values())]
    walls = shapely.polygons(env.boundary).boundary
    near = shapely.distance(shapely.points(pos), walls) < 1.0
    assert near.sum() >= 100
    assert 1 <= len(env.obstacles) <= 4  # a couple of pillars


def test_office_rooms_are_reached_only_through_narrow_doors():
    env = builtin("office")
    rm = env.roadmap
    lines = shapely.linestrings(rm.pos[rm.edges])
    obstacles = shapely.union_all([shapely.polygons(ob) for ob in env.obstacles])
    clearance = shapely.distance(lines, obstacles)
    g = nx.Graph()
    g.add_nodes_from(range(rm.n_vertices))
    # keep only edges a body passes with more than 1 m to every obstacle: no door of
    # width <= 2 m can be crossed, so rooms are cut off from the corridor
    g.add_edges_from(rm.edges[clearance > 1.0].tolist())
    room = env.endpoint_vertex("E0")
    corridor = [
        v for v in env.endpoints.values() if 6.5 < rm.pos[v, 1] < 10.3
    ]  # corridor endpoints
    assert len(corridor) >= 20
    assert not any(nx.has_path(g, room, v) for v in corridor)
    assert nx.has_path(rm.graph(), room, corridor[0])


def test_cached_per_process():
    assert builtin("hall") is builtin("hall")


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(EnvError, match="unknown built-in environment 'garage'") as exc:
        builtin("garage")
    for name in NAMES:
        assert name in str(exc.value)


def test_built_in_sites_are_cached_per_host(tmp_path, monkeypatch) -> None:
    """The first load writes the site as project JSON; later loads read it back, equal to
    the generated one, without building (and so without the geometry library)."""
    import numpy as np


    monkeypatch.setenv("COBRA_CACHE_DIR", str(tmp_path))
    stale = b.cache_file("hall").with_name("hall-0000000000000000.json")
    stale.parent.mkdir(parents=True)
    stale.write_text("{}")
    built = b._host_cached.__wrapped__("hall", b.hall)
    path = b.cache_file("hall")
    assert path.exists() and not stale.exists()  # older generators' files are removed

    def no_build():
        raise AssertionError("built again although the host cache has it")

    loaded = b._host_cached.__wrapped__("hall", no_build)
    assert loaded.source == "builtin:hall" and loaded.name == built.name
    assert np.array_equal(loaded.roadmap.pos, built.roadmap.pos)
    assert np.array_equal(loaded.roadmap.edges, built.roadmap.edges)
    assert loaded.endpoints == built.endpoints and loaded.robot == built.robot
    path.write_text("not json")  # a damaged cache is rebuilt, not an error
    assert b._host_cached.__wrapped__("hall", b.hall).roadmap.n_vertices == built.roadmap.n_vertices
