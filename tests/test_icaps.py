"""Loader for the ICAPS-2015 XML and instance JSON (shared reference data)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from planner.environment import EnvError
from planner.icaps import find_instance, load_icaps_xml, load_instances, start_endpoints

SETS = ["empty-hall-r25", "warehouse-r25"]


def _raw_counts(path):
    root = ET.parse(path).getroot()
    verts = root.findtext("graph/vertices").split()
    edges = [e for e in root.findtext("graph/edges").split(";") if e.strip()]
    undirected = {frozenset(e.split()) for e in edges}
    docks = root.findtext("docks").split()
    first = verts[0].split(",")
    return len(verts), len(undirected), len(docks), (float(first[0]), float(first[1]))


@pytest.mark.parametrize("name", SETS)
def test_counts_and_units(reference, name):
    path = reference / "envs" / f"{name}.xml"
    env = load_icaps_xml(path)
    nv, ne, nd, first = _raw_counts(path)
    assert env.roadmap.n_vertices == nv
    assert env.roadmap.n_edges == ne
    assert len(env.endpoints) == nd
    assert env.roadmap.pos[0, 0] == pytest.approx(first[0] * 0.02)
    assert env.roadmap.pos[0, 1] == pytest.approx(first[1] * 0.02)
    # the site is tens of metres, not thousands of du
    xs = [p[0] for p in env.boundary]
    assert 20 < max(xs) - min(xs) < 80
    assert env.robot.vmax == pytest.approx(1.0)


def test_radius_from_instances(reference):
    hall = load_icaps_xml(reference / "envs" / "empty-hall-r25.xml")
    wh = load_icaps_xml(reference / "envs" / "warehouse-r25.xml")
    assert hall.robot.radius == pytest.approx(0.40)
    assert wh.robot.radius == pytest.approx(0.50)
    assert load_icaps_xml(reference / "envs" / "warehouse-r25.xml", radius=0.3).robot.radius == 0.3


def test_instances(reference):
    insts = load_instances(reference / "instances" / "warehouse-r25.json")
    assert len(insts) == 80
    inst = find_instance(insts, robots=50, seed=3)
    assert inst.robots == 50 and len(inst.starts) == 50
    assert inst.timestep == pytest.approx(0.54)
    assert inst.radius == pytest.approx(0.5)
    env = load_icaps_xml(reference / "envs" / "warehouse-r25.xml")
    starts = start_endpoints(env, inst)
    assert len(set(starts)) == 50
    x, y = env.endpoint_position(starts[0])
    assert math.isclose(x, inst.starts[0][0]) and math.isclose(y, inst.starts[0][1])
    with pytest.raises(EnvError, match="no instance"):
        find_instance(insts, robots=7, seed=1)


def test_bad_xml(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<multiagentproblem><environment>")
    with pytest.raises(EnvError, match="bad.xml: not readable XML"):
        load_icaps_xml(bad)
    wrong = tmp_path / "wrong.xml"
    wrong.write_text("<other/>")
    with pytest.raises(EnvError, match="expected <multiagentproblem>"):
        load_icaps_xml(wrong)
    off = tmp_path / "off.xml"
    off.write_text(
        "<multiagentproblem><environment><obstacles/><boundary>0,0 100,0 100,100 0,100"
        "</boundary></environment><graph><vertices>10,10 20,10</vertices>"
        "<edges>10,10 20,10;</edges></graph><docks>50,50</docks></multiagentproblem>"
    )
    with pytest.raises(EnvError, match="dock 0 .* is not a roadmap vertex"):
        load_icaps_xml(off)
    with pytest.raises(EnvError, match="no such file"):
        load_icaps_xml(tmp_path / "missing.xml")
