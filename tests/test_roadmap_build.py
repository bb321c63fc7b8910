"""Grid roadmap builder: clearance of every edge, narrow passages, components, errors."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon

from planner.environment import EnvError, Environment, RobotSpec
from planner.roadmap_build import FreeSpace, build_grid_roadmap, free_polygon
from planner.wellformed import check_well_formed

R = 0.5


def rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def assert_edges_clear(boundary, obstacles, rm, r: float = R) -> None:
    """Independent check: each edge's r-capsule lies in the free polygon, vertices too."""
    free = Polygon(boundary)
    for ob in obstacles:
        free = free.difference(Polygon(ob))
    walls = free.boundary
    lines = shapely.linestrings(rm.pos[rm.edges])
    assert rm.n_edges > 0
    assert np.all(shapely.covers(free.buffer(1e-9), shapely.buffer(lines, r)))
    assert np.all(shapely.distance(lines, walls) >= r - 1e-9)
    assert np.all(shapely.distance(shapely.points(rm.pos), walls) >= r - 1e-9)
    assert np.all(shapely.contains_xy(free, rm.pos[:, 0], rm.pos[:, 1]))


def two_rooms(door_x: float, door_w: float):
    """Two 10 m x 6 m rooms split by a 0.2 m wall at y = 6 with a door centred at door_x."""
    boundary = rect(0, 0, 10, 12.2)
    obstacles = [
        rect(0, 6, door_x - door_w / 2, 6.2),
        rect(door_x + door_w / 2, 6, 10, 6.2),
    ]
    return boundary, obstacles


def test_empty_square_is_an_8_connected_grid():
    rm = build_grid_roadmap(rect(0, 0, 10, 10), [], R, origin=(0.6, 0.6))
    assert rm.names[:3] == ["V0", "V1", "V2"]
    assert rm.n_vertices == 7 * 7  # x, y = 0.6 … 8.4 (9.7 is too close to the wall)
    lengths = np.unique(np.round(rm.lengths, 6))
    assert lengths.tolist() == [1.3, round(1.3 * 2**0.5, 6)]
    deg = np.bincount(rm.edges.ravel(), minlength=rm.n_vertices)
    assert deg.max() == 8 and deg.min() == 3
    assert rm.n_edges == 2 * 7 * 6 + 2 * 6 * 6


def test_extra_points_come_first_and_keep_their_coordinates():
    pts = [(1.234, 5.678), (8.0, 2.0)]
    rm = build_grid_roadmap(rect(0, 0, 10, 10), [], R, extra_points=pts)
    assert np.allclose(rm.pos[:2], pts, atol=0, rtol=0)
    assert rm.index["V0"] == 0 and rm.index["V1"] == 1
    g = rm.graph()
    assert nx.has_path(g, 0, 1)
    # no grid vertex crowds an extra point
    d = np.hypot(*(rm.pos[2:, None, :] - rm.pos[None, :2, :]).transpose(2, 0, 1))
    assert d.min() >= 1.3 / 4


def test_off_grid_narrow_door_stays_connected():
    # the 1.3 m door is centred between two grid columns: no grid vertex fits the neck
    boundary, obstacles = two_rooms(door_x=5.25, door_w=1.3)
    ends = [(2.0, 2.0), (8.0, 10.0)]
    with pytest.raises(EnvError, match=r"extra point 1 \(8\.000, 10\.000\) is not reachable"):
        build_grid_roadmap(boundary, obstacles, R, extra_points=ends, passages=False)
    rm = build_grid_roadmap(boundary, obstacles, R, extra_points=ends)
    assert nx.has_path(rm.graph(), 0, 1)
    assert_edges_clear(boundary, obstacles, rm)
    # some edge crosses the wall line through the door neck
    a, b = rm.pos[rm.edges[:, 0]], rm.pos[rm.edges[:, 1]]
    crossing = (np.minimum(a[:, 1], b[:, 1]) < 6.0) & (np.maximum(a[:, 1], b[:, 1]) > 6.2)
    assert crossing.any()
    xs = (a[crossing, 0] + b[crossing, 0]) / 2
    assert np.all(np.abs(xs - 5.25) < 0.15 + 1e-9)


def test_door_narrower_than_the_body_is_not_crossed():
    boundary, obstacles = two_rooms(door_x=5.25, door_w=0.98)
    with pytest.raises(EnvError, match="not reachable"):
        build_grid_roadmap(boundary, obstacles, R, extra_points=[(2.0, 2.0), (8.0, 10.0)])


def test_odd_width_aisle_is_connected():
    # a 2.2 m aisle y 5.35 … 7.55: its inflated strip 5.85 … 7.05 misses the grid rows
    # y = 5.8 and 7.1, so only the passage vertices join the two halls
    boundary = rect(0, 0, 30, 12.2)
    obstacles = [rect(4, 0, 26, 5.35), rect(4, 7.55, 26, 12.2)]
    ends = [(2.0, 6.0), (28.0, 6.0)]
    kw = {"extra_points": ends, "origin": (0.6, 0.6)}
    with pytest.raises(EnvError, match="extra point 1 .* not reachable"):
        build_grid_roadmap(boundary, obstacles, R, passages=False, **kw)
    rm = build_grid_roadmap(boundary, obstacles, R, **kw)
    assert_edges_clear(boundary, obstacles, rm)
    aisle = (rm.pos[:, 0] > 5) & (rm.pos[:, 0] < 25)
    assert aisle.sum() >= 20  # a chain of vertices along the aisle centre
    assert np.allclose(rm.pos[aisle, 1], 6.45, atol=0.05)
    assert nx.has_path(rm.graph(), 0, 1)


def one_lane_corridor(with_bay: bool) -> Environment:
    """A 10 m corridor just over 2r wide; endpoints L, R at the ends and M in the middle.

    With ``with_bay`` M sits in a side bay 1.4 m off the corridor centre line.
    """
    w = 2 * R + 0.05
    if with_bay:
        boundary = [(0, 0), (10, 0), (10, w), (5.7, w), (5.7, w + 1.6), (4.3, w + 1.6), (4.3, w)]
        boundary += [(0, w)]
        mid = (5.0, w / 2 + 1.4)
    else:
        boundary = rect(0, 0, 10, w)
        mid = (5.0, w / 2)
    ends = [(0.6, w / 2), mid, (9.4, w / 2)]
    rm = build_grid_roadmap(boundary, [], R, extra_points=ends)
    assert_edges_clear(boundary, [], rm)
    return Environment("corridor", boundary, [], rm, {"L": 0, "M": 1, "R": 2}, RobotSpec(radius=R))


def test_one_lane_corridor_with_endpoint_in_it_fails_with_the_right_blocker():
    rep = check_well_formed(one_lane_corridor(with_bay=False))
    assert rep.connected and not rep.well_formed
    assert rep.failing_pairs == 1
    (f,) = rep.failures
    assert {f.a, f.b} == {"L", "R"}
    assert f.blockers == ["M"]


def test_one_lane_corridor_with_bay_is_well_formed():
    rep = check_well_formed(one_lane_corridor(with_bay=True))
    assert rep.well_formed, rep.failures


def test_sealed_room_is_dropped_and_extra_point_inside_it_is_reported():
    boundary = rect(0, 0, 20, 10)
    ring = [rect(10, 2, 18, 2.2), rect(10, 7.8, 18, 8), rect(10, 2, 10.2, 8), rect(17.8, 2, 18, 8)]
    rm = build_grid_roadmap(boundary, ring, R, extra_points=[(3.0, 5.0)])
    inside = (rm.pos[:, 0] > 10.2) & (rm.pos[:, 0] < 17.8) & (rm.pos[:, 1] > 2.2)
    inside &= rm.pos[:, 1] < 7.8
    assert not inside.any()
    assert nx.is_connected(rm.graph())
    with pytest.raises(EnvError, match=r"extra point 1 \(14\.000, 5\.000\) is not reachable"):
        build_grid_roadmap(boundary, ring, R, extra_points=[(3.0, 5.0), (14.0, 5.0)])


def test_bad_extra_points_are_named():
    with pytest.raises(EnvError, match=r"extra point 1 \(0\.300, 5\.000\) is only 0\.300 m"):
        build_grid_roadmap(rect(0, 0, 10, 10), [], R, extra_points=[(5, 5), (0.3, 5)])
    with pytest.raises(EnvError, match="extra point 0 .* outside the free space"):
        build_grid_roadmap(rect(0, 0, 10, 10), [], R, extra_points=[(12, 5)])
    with pytest.raises(EnvError, match="extra points 0 and 1 coincide"):
        build_grid_roadmap(rect(0, 0, 10, 10), [], R, extra_points=[(5, 5), (5, 5)])
    with pytest.raises(EnvError, match="no vertex fits"):
        build_grid_roadmap(rect(0, 0, 0.8, 0.8), [], R)
    with pytest.raises(EnvError, match="wall margin"):
        build_grid_roadmap(rect(0, 0, 10, 10), [], R, wall_margin=0.3)


def test_clearance_is_exact_at_an_obstacle_corner():
    square = rect(4, 4, 6, 6)
    fs = FreeSpace(free_polygon(rect(0, 0, 10, 10), [square]))
    u, v = np.array([1.0, 1.0]) / 2**0.5, np.array([1.0, -1.0]) / 2**0.5
    for d, ok in ((0.499, False), (0.501, True)):
        # a segment passing the corner (6, 6) at distance d, square to the diagonal
        a, b = 6 + d * u - 1.5 * v, 6 + d * u + 1.5 * v
        assert abs(LineString([a, b]).distance(Polygon(square)) - d) < 1e-12
        assert fs.segments_clear(a[None], b[None], R).tolist() == [ok]
    pts = np.array([[5.0, 6.6], [5.0, 6.4], [0.45, 3.0], [5.0, 5.0]])
    assert fs.points_clear(pts, R).tolist() == [True, False, False, False]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.floats(1, 17), st.floats(1, 11), st.floats(0.2, 4), st.floats(0.2, 4)),
        max_size=6,
    ),
    st.floats(0.3, 0.8),
    st.floats(0.9, 1.6),
)
def test_random_obstacles_every_edge_is_clear(boxes, r, spacing):
    boundary = rect(0, 0, 20, 14)
    obstacles = [rect(x, y, min(x + w, 19.5), min(y + h, 13.5)) for x, y, w, h in boxes]
    rm = build_grid_roadmap(boundary, obstacles, r, spacing=spacing)
    assert nx.is_connected(rm.graph())
    assert_edges_clear(boundary, obstacles, rm, r)
    assert rm.lengths.max() <= 1.5 * spacing + 1e-9


def test_warehouse_sized_site_is_one_connected_roadmap():
    boundary = rect(0, 0, 45, 40)
    obstacles = [rect(6.4, 3.8 + 5.2 * k, 40.3, 5.2 + 5.2 * k) for k in range(7)]
    rm = build_grid_roadmap(boundary, obstacles, R)
    assert rm.n_vertices > 500
    assert nx.is_connected(rm.graph())
