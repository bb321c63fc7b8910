"""Loaders for the public COBRA ICAPS-2015 data (``<multiagentproblem>`` XML, instance JSON).

Units at this edge: 1 distance unit (du) = 2 cm, time in ms, speed in du/ms
(0.05 du/ms = 1 m/s). Everything returned is SI (m, s, m/s).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from planner.environment import EnvError, Environment, Point, Roadmap, RobotSpec

#: metres per distance unit
DU = 0.02
#: seconds per time unit
MS = 0.001


def du_to_m(v: float) -> float:
    """Distance units (2 cm) to metres."""
    return v * DU


def speed_to_si(v: float) -> float:
    """du/ms to m/s."""
    return v * DU / MS


def _points(text: str | None, where: str) -> list[Point]:
    """Parse ``x,y x,y …`` in du into metres."""
    out: list[Point] = []
    for tok in (text or "").split():
        try:
            xs, ys = tok.split(",")
            x, y = float(xs), float(ys)
        except ValueError:
            raise EnvError(f"{where}: bad coordinate {tok!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise EnvError(f"{where}: non-finite coordinate {tok!r}")
        out.append((du_to_m(x), du_to_m(y)))
    return out


def _key(p: Point) -> tuple[float, float]:
    return (round(p[0], 6), round(p[1], 6))


def load_icaps_xml(path: str | Path, radius: float | None = None) -> Environment:
    """Load an ICAPS-2015 ``<multiagentproblem>`` file as an :class:`Environment`.

    Vertices are named ``V<i>`` in file order and endpoints (docks) ``E<i>`` in file order.
    The robot radius/speed come from the first ``agents/agent`` if present, else ``radius``
    (m) or the default body.
    """
    p = Path(path)
    where = str(p)
    try:
        root = ET.parse(p).getroot()
    except FileNotFoundError:
        raise EnvError(f"{where}: no such file") from None
    except (ET.ParseError, OSError) as exc:
        raise EnvError(f"{where}: not readable XML ({exc})") from None
    if root.tag != "multiagentproblem":
        raise EnvError(f"{where}: root element is <{root.tag}>, expected <multiagentproblem>")
    boundary = _points(root.findtext("environment/boundary"), f"{where}: boundary")
    obstacles = [
        _points(o.text, f"{where}: obstacle {i}")
        for i, o in enumerate(root.findall("environment/obstacles/obstacle"))
    ]
    verts = _points(root.findtext("graph/vertices"), f"{where}: graph/vertices")
    index = {_key(v): i for i, v in enumerate(verts)}
    edges: list[tuple[int, int]] = []
    for chunk in (root.findtext("graph/edges") or "").split(";"):
        if not chunk.strip():
            continue
        ends = _points(chunk, f"{where}: graph/edges")
        if len(ends) != 2:
            raise EnvError(f"{where}: edge {chunk.strip()!r} does not have two points")
        try:
            edges.append((index[_key(ends[0])], index[_key(ends[1])]))
        except KeyError:
            raise EnvError(f"{where}: edge {chunk.strip()!r} ends off the vertex list") from None
    endpoints: dict[str, int] = {}
    for i, d in enumerate(_points(root.findtext("docks"), f"{where}: docks")):
        if _key(d) not in index:
            raise EnvError(f"{where}: dock {i} at {d} is not a roadmap vertex")
        endpoints[f"E{i}"] = index[_key(d)]
    robot = RobotSpec(radius=radius) if radius is not None else _sibling_robot(p)
    agents = root.findall("agents/agent")
    if agents and radius is None:
        a = agents[0].attrib
        try:
            robot = RobotSpec(
                radius=du_to_m(float(a.get("radius", 25))),
                vmax=speed_to_si(float(a.get("maxspeed", 0.05))),
            )
        except ValueError:
            raise EnvError(f"{where}: agent radius/maxspeed is not a number") from None
    env = Environment(
        name=p.stem,
        boundary=boundary,
        obstacles=obstacles,
        roadmap=Roadmap([f"V{i}" for i in range(len(verts))], verts, edges),
        endpoints=endpoints,
        robot=robot,
        source=where,
    )
    env.validate()
    return env


def _sibling_robot(xml_path: Path) -> RobotSpec:
    """Body from the instance file beside the XML (``../instances/<stem>.json``), if any.

    The shared data keeps radius and speed in the instance file, not in the environment.
    """
    cand = xml_path.parent.parent / "instances" / f"{xml_path.stem}.json"
    try:
        first = json.loads(cand.read_text())["instances"][0]
        return RobotSpec(
            radius=du_to_m(float(first["radius"])), vmax=speed_to_si(float(first["maxspeed"]))
        )
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return RobotSpec()


@dataclass(frozen=True)
class Instance:
    """One original problem instance, in SI units."""

    instance: int
    robots: int
    seed: int
    timestep: float  # δ in s
    radius: float  # m
    vmax: float  # m/s
    starts: list[Point]  # m


def load_instances(path: str | Path) -> list[Instance]:
    """Load the compact instance JSON of the shared reference data (converted to SI)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        out = []
        for d in data["instances"]:
            out.append(
                Instance(
                    instance=int(d["instance"]),
                    robots=int(d["robots"]),
                    seed=int(d["seed"]),
                    timestep=float(d["timestep_ms"]) * MS,
                    radius=du_to_m(float(d["radius"])),
                    vmax=speed_to_si(float(d["maxspeed"])),
                    starts=[(du_to_m(float(x)), du_to_m(float(y))) for x, y in d["starts"]],
                )
            )
    except FileNotFoundError:
        raise EnvError(f"{p}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise EnvError(f"{p}: not a valid instance file ({type(exc).__name__}: {exc})") from None
    for inst in out:
        if len(inst.starts) != inst.robots:
            raise EnvError(
                f"{p}: instance {inst.instance} has {len(inst.starts)} starts "
                f"for {inst.robots} robots"
            )
    return out


def find_instance(instances: list[Instance], robots: int, seed: int) -> Instance:
    """The instance with ``robots`` robots and ``seed``; :class:`EnvError` if none."""
    for inst in instances:
        if inst.robots == robots and inst.seed == seed:
            return inst
    raise EnvError(f"no instance with {robots} robots and seed {seed}")


def start_endpoints(env: Environment, inst: Instance) -> list[str]:
    """Names of the endpoints where the instance's robots start."""
    where = {
        _key((float(x), float(y))): n
        for n, (x, y) in ((n, env.roadmap.pos[v]) for n, v in env.endpoints.items())
    }
    out = []
    for s in inst.starts:
        name = where.get(_key(s))
        if name is None:
            raise EnvError(f"instance {inst.instance}: start {s} is not an endpoint of {env.name}")
        out.append(name)
    return out
