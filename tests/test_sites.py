"""Site importers (Open-RMF, map_server maps, MovingAI) and the doctor, on written fixtures
and on the shared samples (skipped when /work/shared/reference is absent)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from sitefixtures import write_ros_map

from cobra_cli.main import main
from planner.doctor import fix_endpoints
from planner.envfile import load_env_json, save_env_json
from planner.environment import EnvError, Environment, Roadmap, RobotSpec
from planner.envjson import load_environment
from planner.sites import SiteOptions, load_site
from planner.sites.common import parse_spec
from planner.sites.movingai import load_movingai
from planner.terp import TerpParams, TerpPlanner
from planner.wellformed import check_well_formed

SHARED = Path(
    os.environ.get(
        "COBRA_REFERENCE", Path(__file__).resolve().parents[2] / "shared" / "reference" / "x"
    )
).parent
RMF = SHARED / "open-rmf"
MAI = SHARED / "movingai"


def need(folder: Path) -> Path:
    if not folder.is_dir():
        pytest.skip(f"sample folder {folder} not found (set COBRA_REFERENCE to run this test)")
    return folder


# ---------------------------------------------------------------- Open-RMF fixtures


def _lane(a: int, b: int, graph: int = 0, two: bool = True) -> list[object]:
    return [a, b, {"bidirectional": [4, two], "graph_idx": [2, graph]}]


def building(path: Path, *, lanes_l1=None, lifts=None) -> Path:
    """A two-level building: L1 a 10 m square loop (100 px/m, y down), L2 a short corridor."""
    s = 100.0
    v1 = [
        [0.0, 0.0, 0, "a", {"is_parking_spot": [4, True]}],
        [1000.0, 0.0, 0, ""],
        [1000.0, 1000.0, 0, "c", {"is_charger": [4, True]}],
        [0.0, 1000.0, 0, ""],
        [500.0, 500.0, 0, "mid"],
        [-200.0, -200.0, 0, ""],  # wall corners
        [1200.0, -200.0, 0, ""],
    ]
    lanes = lanes_l1 or [
        _lane(0, 1, two=False),
        _lane(1, 2, two=False),
        _lane(2, 3, two=False),
        _lane(3, 0, two=False),
        _lane(0, 4, graph=1),
    ]
    doc = {
        "coordinate_system": "reference_image",
        "name": "twolevel",
        "lifts": lifts or {},
        "levels": {
            "L1": {
                "vertices": v1,
                "lanes": lanes,
                "walls": [[5, 6, {}]],
                "measurements": [[0, 1, {"distance": [3, 1000.0 / s]}]],
            },
            "L2": {
                "vertices": [[0.0, 0.0, 0, "x"], [400.0, 0.0, 0, "y"], [800.0, 0.0, 0, "z"]],
                "lanes": [_lane(0, 1), _lane(1, 2)],
                "measurements": [[0, 2, {"distance": [3, 8.0]}]],
            },
        },
    }
    path.write_text(yaml.safe_dump(doc))
    return path


def test_building_levels_graphs_and_scale(tmp_path: Path) -> None:
    f = building(tmp_path / "site.building.yaml")
    imp = load_site(f, SiteOptions(radius=0.3))
    env = imp.env
    assert env.name == "twolevel-L1-g0"  # graph 0 has the most lanes, L1 is its first level
    assert sorted(env.endpoints) == ["a", "c"]
    assert env.endpoint_position("c") == pytest.approx((10.0, -10.0))  # 100 px/m, y flipped
    assert len(env.obstacles) == 1  # the wall
    assert any("levels L1, L2" in n for n in imp.notes)
    l2 = load_site(f, SiteOptions(radius=0.3, level="L2")).env
    assert l2.endpoint_position("z") == pytest.approx((8.0, 0.0))
    assert sorted(l2.endpoints) == ["x", "y", "z"]
    g1 = load_site(f, SiteOptions(radius=0.3, graph=1)).env
    assert sorted(g1.endpoints) == ["a", "mid"]
    assert g1.roadmap.oneway_pairs() == []


def test_building_one_way_lanes_are_obeyed(tmp_path: Path) -> None:
    env = load_site(building(tmp_path / "s.building.yaml"), SiteOptions(radius=0.3)).env
    rm = env.roadmap
    assert len(rm.oneway_pairs()) == 4
    # a -> c goes a, v1, c (20 m); c -> a must go round via v3 (20 m), never back the way
    planner = TerpPlanner(rm, TerpParams(delta=0.5, radius=0.3, vmax=1.0))
    a, c = env.endpoint_vertex("a"), env.endpoint_vertex("c")
    back = planner.plan(c, a, 0.0, 0.0, [])
    assert back is not None
    xs = {(round(float(x), 3), round(float(y), 3)) for x, y in back.xy}
    assert (0.0, -10.0) in xs and (10.0, 0.0) not in xs
    assert check_well_formed(env).well_formed
    # JSON keeps the directions
    save_env_json(env, tmp_path / "s.json")
    again = load_env_json(tmp_path / "s.json")
    assert again.roadmap.oneway_pairs() == rm.oneway_pairs()


def test_one_way_dead_end_is_not_well_formed() -> None:
    rm = Roadmap(["a", "b", "c"], [(0, 0), (5, 0), (10, 0)], [(0, 1)], oneway=[(1, 2)])
    env = Environment("line", [(-1, -1), (11, -1), (11, 1), (-1, 1)], [], rm, {"a": 0, "c": 2})
    rep = check_well_formed(env)
    assert not rep.well_formed  # c can be reached but not left


def test_building_lanes_near_walls_noted(tmp_path: Path) -> None:
    f = building(tmp_path / "s.building.yaml")
    assert not any(
        "within the body radius" in n for n in load_site(f, SiteOptions(radius=0.3)).notes
    )
    notes = load_site(f, SiteOptions(radius=2.5)).notes  # the wall runs 2 m north of a
    assert any(
        "3 lanes pass within the body radius of a wall: a-v1, a-v3, v1-c" in n for n in notes
    )


def test_show_and_deploy_import(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from deploy.local import import_site

    f = building(tmp_path / "s.building.yaml")
    assert main(["env", "show", str(f), "--radius", "0.3", "--out", str(tmp_path / "s.png")]) == 0
    assert (tmp_path / "s.png").stat().st_size > 0
    cfg = tmp_path / "fleet.yaml"
    cfg.write_text("rmf_fleet:\n  profile: {footprint: 0.3}\n")
    out = import_site(str(f), str(cfg), tmp_path)
    env = load_env_json(out)
    assert sorted(env.endpoints) == ["a", "c"] and env.robot.radius == 0.3
    assert import_site("warehouse", None, tmp_path) == "warehouse"
    with pytest.raises(EnvError, match="site files"):
        import_site("warehouse", str(cfg), tmp_path)


def test_building_lifts_reported(tmp_path: Path) -> None:
    f = building(tmp_path / "s.building.yaml", lifts={"lift1": {"x": 1}})
    imp = load_site(f, SiteOptions(radius=0.3))
    assert any("lifts are not supported" in n for n in imp.notes)


def one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cobra: error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_building_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = one_line_error(["env", "check", str(tmp_path / "none.building.yaml")], capsys)
    assert "no such file" in err
    bad = building(tmp_path / "bad.building.yaml", lanes_l1=[_lane(0, 1), _lane(1, 9)])
    err = one_line_error(["env", "check", str(bad)], capsys)
    assert "lane 1 joins vertex 9, which does not exist" in err
    ok = building(tmp_path / "ok.building.yaml")
    err = one_line_error(["env", "check", str(ok), "--graph", "7"], capsys)
    assert "no lanes with graph_idx 7 (graphs present: 0, 1)" in err
    err = one_line_error(["env", "check", str(ok), "--level", "L9"], capsys)
    assert "no level 'L9'" in err
    (tmp_path / "junk.building.yaml").write_text("levels: [1, 2\n")
    assert "malformed YAML" in one_line_error(
        ["env", "check", str(tmp_path / "junk.building.yaml")], capsys
    )


def test_navgraph(tmp_path: Path) -> None:
    doc = {
        "building_name": "nav",
        "levels": {
            "L1": {
                "vertices": [
                    [0.0, 0.0, {"name": "dock", "is_charger": True}],
                    [4.0, 0.0, {"name": ""}],
                    [8.0, 0.0, {"name": "shelf"}],
                    [4.0, 4.0, {"name": "gate", "is_holding_point": True}],
                ],
                # both directions listed = two-way; 1 -> 3 alone = one-way
                "lanes": [[0, 1, {}], [1, 0, {}], [1, 2, {}], [2, 1, {}], [1, 3, {}], [3, 2, {}]],
            }
        },
    }
    f = tmp_path / "0.yaml"
    f.write_text(yaml.safe_dump(doc))
    env = load_environment(f"{f}#radius=0.4")
    assert sorted(env.endpoints) == ["dock", "gate", "shelf"]
    names = env.roadmap.names
    assert sorted((names[a], names[b]) for a, b in env.roadmap.oneway_pairs()) == [
        ("gate", "shelf"),
        ("v1", "gate"),
    ]
    assert env.robot.radius == 0.4


def test_fleet_config_sets_body(tmp_path: Path) -> None:
    cfg = tmp_path / "fleet.yaml"
    cfg.write_text("rmf_fleet:\n  limits: {linear: [0.7, 1.0]}\n  profile: {footprint: 0.25}\n")
    f = building(tmp_path / "s.building.yaml")
    env = load_site(f, SiteOptions(fleet_config=str(cfg))).env
    assert env.robot == RobotSpec(radius=0.25, vmax=0.7)
    env = load_site(f, SiteOptions(fleet_config=str(cfg), radius=0.2)).env
    assert env.robot.radius == 0.2


# ---------------------------------------------------------------- the doctor


def corridor() -> Environment:
    """A 12 m corridor (vertices every 1 m) with endpoints on the lane and off it in bays."""
    pos = [(float(i), 0.0) for i in range(13)] + [(2.0, 1.0), (6.0, 1.0), (10.0, 1.0)]
    edges = [(i, i + 1) for i in range(12)] + [(2, 13), (6, 14), (10, 15)]
    rm = Roadmap([f"V{i}" for i in range(len(pos))], pos, edges)
    ends = {"west": 0, "east": 12, "mid": 6, "bay1": 13, "bay2": 14, "bay3": 15}
    return Environment(
        "corridor", [(-1, -1), (13, -1), (13, 2), (-1, 2)], [], rm, ends, RobotSpec(0.3)
    )


def test_doctor_drops_the_blocker_and_says_why() -> None:
    env = corridor()
    assert not check_well_formed(env).well_formed
    res = fix_endpoints(env)
    assert check_well_formed(res.env).well_formed
    assert [d.name for d in res.dropped] == ["mid"]
    assert res.dropped[0].reason().startswith("blocks ")
    assert "mid" in res.blocking
    assert len(res.kept) == 5
    # keeping mid costs the two ends of the corridor instead
    res2 = fix_endpoints(env, keep=["mid"])
    assert "mid" in res2.kept and check_well_formed(res2.env).well_formed
    with pytest.raises(EnvError, match="not an endpoint"):
        fix_endpoints(env, keep=["nope"])


def test_env_fix_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "corridor.json"
    save_env_json(corridor(), src)
    out = tmp_path / "fixed.json"
    assert main(["env", "fix", str(src), "--out", str(out), "--png", str(tmp_path / "f.png")]) == 0
    text = capsys.readouterr().out
    assert "kept    : 5 of 6 endpoints" in text and "mid: blocks" in text
    assert sorted(json.loads(out.read_text())["endpoints"]) == [
        "bay1",
        "bay2",
        "bay3",
        "east",
        "west",
    ]
    assert (tmp_path / "f.png").stat().st_size > 0
    assert main(["env", "check", str(out)]) == 0
    assert main(["env", "show", str(src), "--doctor", "--out", str(tmp_path / "d.png")]) == 0


# ---------------------------------------------------------------- MovingAI

GRID = """type octile
height 5
width 6
map
......
.@@.@.
......
.@....
....T.
"""


def test_movingai_grid(tmp_path: Path) -> None:
    f = tmp_path / "g.map"
    f.write_text(GRID)
    e8 = load_movingai(f, SiteOptions(cell=2.0, endpoints="auto")).env
    e4 = load_movingai(f, SiteOptions(cell=2.0, connect=4)).env
    assert e8.roadmap.n_vertices == e4.roadmap.n_vertices == 30 - 5
    assert e4.roadmap.n_edges < e8.roadmap.n_edges
    # no corner cutting: x0y0 (north-west) and x1y0 are fine, but x0y0 - x1y1 is a blocked cell
    names = e8.roadmap.names
    pairs = {(names[u], names[v]) for u, v in e8.roadmap.edges.tolist()}
    pairs |= {(b, a) for a, b in pairs}
    assert ("x0y0", "x1y0") in pairs and ("x0y0", "x1y1") not in pairs
    assert ("x2y2", "x3y3") in pairs  # x3y2 and x2y3 are both passable
    assert ("x2y2", "x3y1") not in pairs  # x2y1 is '@'
    assert ("x0y1", "x1y0") not in pairs  # x1y1 is '@'
    assert e8.roadmap.pos[e8.roadmap.index["x0y0"]].tolist() == [1.0, 9.0]
    assert check_well_formed(e8).well_formed and len(e8.endpoints) >= 3
    given = tmp_path / "ends.yaml"
    given.write_text("dock: [0, 0]\nbay: [5, 2]\n")
    env = load_movingai(f, SiteOptions(endpoints=str(given))).env
    assert env.endpoint_position("bay") == pytest.approx((5.5, 2.5))


def test_movingai_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "short.map"
    f.write_text(GRID.replace("....T.\n", ""))
    assert "header says height 5 but there are 4 rows" in one_line_error(
        ["env", "check", str(f)], capsys
    )
    err = one_line_error(["env", "check", str(tmp_path / "g.map"), "--cell", "1"], capsys)
    assert "no such file" in err


# ---------------------------------------------------------------- ROS map_server maps


def ros_map(folder: Path, **kw: bool) -> Path:
    """The drawn 120 x 80 px map (12 m x 8 m at 0.1 m, origin (-1, -2))."""
    return write_ros_map(folder, (120, 80), **kw)


def test_rosmap_auto_and_given(tmp_path: Path) -> None:
    y = ros_map(tmp_path)
    imp = load_site(y, SiteOptions(radius=0.3))
    env = imp.env
    assert check_well_formed(env).well_formed and len(env.endpoints) >= 10
    assert any("unknown pixels treated as occupied" in n for n in imp.notes)
    xs = [p[0] for p in env.boundary]
    assert min(xs) == pytest.approx(-1.0 + 0.3) and max(xs) == pytest.approx(11.0 - 0.3)
    # the shelf (rows 30-40 from the top = y 2.0 .. 3.0 m) holds no roadmap vertex
    p = env.roadmap.pos
    assert not np.any((p[:, 0] > 1.0) & (p[:, 0] < 8.0) & (p[:, 1] > 2.0) & (p[:, 1] < 3.0))
    poses = tmp_path / "poses.yaml"
    poses.write_text("- {name: dock, x: 0.5, y: 4.0}\n- {name: pick, x: 5.0, y: 0.0}\n")
    env2 = load_site(y, SiteOptions(radius=0.3, endpoints=str(poses))).env
    assert env2.endpoint_position("dock") == pytest.approx((0.5, 4.0))
    asc = ros_map(tmp_path, ascii_pgm=True)
    assert load_site(asc, SiteOptions(radius=0.3)).env.roadmap.n_vertices == env.roadmap.n_vertices


def test_rosmap_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    y = ros_map(tmp_path, truncate=True)
    err = one_line_error(["env", "check", str(y)], capsys)
    assert "PGM header says 120 x 80 pixels (9600 bytes) but the data has 9000 bytes" in err
    (tmp_path / "map.pgm").unlink()
    assert "image map.pgm does not exist" in one_line_error(["env", "check", str(y)], capsys)
    (tmp_path / "map.pgm").write_bytes(b"\x89PNG....")
    assert "not a PGM image" in one_line_error(["env", "check", str(y)], capsys)
    y.write_text("image: map.pgm\n")
    assert "'resolution' is missing" in one_line_error(["env", "check", str(y)], capsys)


def test_spec_options() -> None:
    assert parse_spec("a.map#cell=0.5,connect=4,fleet=f.yaml") == (
        "a.map",
        {"cell": 0.5, "connect": 4, "fleet_config": "f.yaml"},
    )
    with pytest.raises(EnvError, match="bad site option"):
        parse_spec("a.map#colour=red")
    with pytest.raises(EnvError, match="bad value"):
        parse_spec("a.map#cell=big")


# ---------------------------------------------------------------- the samples


def test_sample_office_building(capsys: pytest.CaptureFixture[str]) -> None:
    folder = need(RMF)
    spec = f"{folder / 'office.building.yaml'}#fleet={folder / 'office.tinyRobot_config.yaml'}"
    env = load_environment(spec)
    assert env.robot == RobotSpec(radius=0.3, vmax=0.5)
    assert {"pantry", "lounge", "coe", "tinyRobot1_charger", "supplies"} <= set(env.endpoints)
    assert len(env.endpoints) == 14
    rep = check_well_formed(env)
    assert not rep.well_formed
    res = fix_endpoints(env)
    assert check_well_formed(res.env).well_formed
    assert len(res.kept) + len(res.dropped) == 14 and len(res.kept) == 9
    keep = fix_endpoints(env, keep=["patrol_A1"])
    assert "patrol_A1" in keep.kept and check_well_formed(keep.env).well_formed


def test_sample_movingai_warehouse() -> None:
    folder = need(MAI)
    env = load_environment(f"{folder / 'warehouse-10-20-10-2-2.map'}#max_endpoints=30")
    assert env.roadmap.n_vertices == 9776
    assert len(env.endpoints) == 30 and check_well_formed(env).well_formed
