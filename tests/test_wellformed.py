"""Well-formedness check on the shared ICAPS files and tiny hand-made corridors."""

from __future__ import annotations

import pytest

from planner.environment import Environment, RobotSpec, make_roadmap
from planner.icaps import load_icaps_xml
from planner.wellformed import check_well_formed


def corridor(with_bay: bool) -> Environment:
    """A one-lane corridor 0..10 m; endpoints at both ends and one in the middle.

    With ``with_bay`` the middle endpoint sits in a side bay 1.5 m off the lane, so it
    no longer blocks the lane.
    """
    pts = [(float(x), 0.0) for x in range(11)]
    edges = [(i, i + 1) for i in range(10)]
    if with_bay:
        pts.append((5.0, 1.5))
        edges.append((5, 11))
        mid = 11
    else:
        mid = 5
    rm = make_roadmap(pts, edges)
    return Environment(
        name="corridor",
        boundary=[(-1, -1), (11, -1), (11, 3), (-1, 3)],
        obstacles=[],
        roadmap=rm,
        endpoints={"L": 0, "M": mid, "R": 10},
        robot=RobotSpec(radius=0.4),
    )


def test_endpoint_in_one_lane_corridor_fails_with_pair_and_blocker():
    rep = check_well_formed(corridor(with_bay=False))
    assert rep.connected
    assert not rep.well_formed
    assert rep.failing_pairs == 1
    (f,) = rep.failures
    assert {f.a, f.b} == {"L", "R"}
    assert f.blockers == ["M"]


def test_endpoint_in_bay_is_well_formed():
    rep = check_well_formed(corridor(with_bay=True))
    assert rep.well_formed, rep.failures


def test_radius_matters():
    # with a body of 0.8 m the bay endpoint (1.5 m off the lane) blocks the lane again
    rep = check_well_formed(corridor(with_bay=True), radius=0.8)
    assert not rep.well_formed
    assert any({f.a, f.b} == {"L", "R"} and f.blockers == ["M"] for f in rep.failures)


def test_disconnected_roadmap_is_not_well_formed():
    env = corridor(with_bay=True)
    rm = make_roadmap([(0.0, 0.0), (1.0, 0.0), (5.0, 0.0), (6.0, 0.0)], [(0, 1), (2, 3)])
    env = Environment("split", env.boundary, [], rm, {"A": 0, "B": 3}, env.robot)
    rep = check_well_formed(env)
    assert not rep.connected and not rep.well_formed
    assert rep.failures[0].blockers == []


@pytest.mark.parametrize("name", ["empty-hall-r25", "warehouse-r25"])
def test_shared_files_are_well_formed(reference, name):
    rep = check_well_formed(load_icaps_xml(reference / "envs" / f"{name}.xml"))
    assert rep.well_formed, rep.failures[:5]
    assert rep.endpoints > 100
