"""The project's own environment file format (JSON): its schema, writing and reading.

Format (version 1, SI units; documented in docs/ENVIRONMENTS.md)::

    {"format": "cobra-fleet-env", "version": 1, "name": "my-site",
     "robot": {"radius": 0.5, "vmax": 1.0},
     "boundary": [[x, y], ...],
     "obstacles": [[[x, y], ...], ...],
     "vertices": {"V0": [x, y], ...},
     "edges": [["V0", "V1"], ...],
     "endpoints": {"E0": "V0", ...},
     "oneway": [["V3", "V4"], ...]}

``oneway`` (optional) lists edges that may be driven only from the first vertex to the
second; every other edge is two-way. Loading by name or path (built-in sites, ICAPS XML,
site files, these files) is :func:`planner.envjson.load_environment`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from planner.environment import RADIUS, VMAX, EnvError, Environment, Roadmap, RobotSpec

XY = tuple[float, float]


class _Robot(BaseModel):
    model_config = ConfigDict(extra="forbid")
    radius: float = Field(default=RADIUS, gt=0)
    vmax: float = Field(default=VMAX, gt=0)


class EnvFile(BaseModel):
    """Schema of an environment JSON file."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["cobra-fleet-env"] = "cobra-fleet-env"
    version: Literal[1] = 1
    name: str
    robot: _Robot = Field(default_factory=_Robot)
    boundary: list[XY]
    obstacles: list[list[XY]] = Field(default_factory=list)
    vertices: dict[str, XY]
    edges: list[tuple[str, str]]
    endpoints: dict[str, str]
    oneway: list[tuple[str, str]] = Field(default_factory=list)

    @field_validator("boundary", "vertices", "obstacles")
    @classmethod
    def _finite(cls, v: object) -> object:
        def walk(x: object) -> None:
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError("coordinates must be finite numbers")
            if isinstance(x, (list, tuple)):
                for y in x:
                    walk(y)
            if isinstance(x, dict):
                for y in x.values():
                    walk(y)

        walk(v)
        return v


def to_json_dict(env: Environment) -> dict[str, object]:
    """The JSON-ready form of ``env``."""
    rm = env.roadmap
    out: dict[str, object] = {
        "format": "cobra-fleet-env",
        "version": 1,
        "name": env.name,
        "robot": {"radius": env.robot.radius, "vmax": env.robot.vmax},
        "boundary": [[float(x), float(y)] for x, y in env.boundary],
        "obstacles": [[[float(x), float(y)] for x, y in ob] for ob in env.obstacles],
        "vertices": {
            n: [float(p[0]), float(p[1])] for n, p in zip(rm.names, rm.pos.tolist(), strict=True)
        },
        "edges": [[rm.names[u], rm.names[v]] for u, v in rm.edges.tolist()],
        "endpoints": {e: rm.names[v] for e, v in env.endpoints.items()},
    }
    if rm.oneway_from:
        out["oneway"] = [[rm.names[a], rm.names[b]] for a, b in rm.oneway_pairs()]
    return out


def save_env_json(env: Environment, path: str | Path) -> None:
    """Write ``env`` to ``path`` in the project's JSON format."""
    Path(path).write_text(json.dumps(to_json_dict(env), indent=1))


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err["loc"]) or "file"
    return f"{loc}: {err['msg']}"


def load_env_json(
    path: str | Path, *, source: str | None = None, trusted: bool = False
) -> Environment:
    """Load an environment JSON file; :class:`EnvError` with a one-line reason if bad.

    ``source`` overrides the recorded source (default: the path); ``trusted`` skips the
    geometric validation (for files this project wrote after validating them).
    """
    p = Path(path)
    try:
        raw = json.loads(p.read_text())
    except FileNotFoundError:
        raise EnvError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise EnvError(f"{p}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise EnvError(f"{p}: malformed JSON (line {exc.lineno}: {exc.msg})") from None
    try:
        f = EnvFile.model_validate(raw)
    except ValidationError as exc:
        raise EnvError(f"{p}: {_first_error(exc)}") from None
    names = list(f.vertices)
    index = {n: i for i, n in enumerate(names)}
    edges = []
    for a, b in f.edges:
        if a not in index or b not in index:
            raise EnvError(f"{p}: edge {a}-{b} names a vertex that is not in 'vertices'")
        edges.append((index[a], index[b]))
    oneway = []
    for a, b in f.oneway:
        if a not in index or b not in index:
            raise EnvError(f"{p}: one-way edge {a}-{b} names a vertex that is not in 'vertices'")
        oneway.append((index[a], index[b]))
    endpoints = {}
    for e, v in f.endpoints.items():
        if v not in index:
            raise EnvError(f"{p}: endpoint {e} ({v}) is not on the roadmap")
        endpoints[e] = index[v]
    env = Environment(
        name=f.name,
        boundary=[(float(q[0]), float(q[1])) for q in f.boundary],
        obstacles=[[(float(q[0]), float(q[1])) for q in ob] for ob in f.obstacles],
        roadmap=Roadmap(names, [f.vertices[n] for n in names], edges, oneway),
        endpoints=endpoints,
        robot=RobotSpec(radius=f.robot.radius, vmax=f.robot.vmax),
        source=source or str(p),
    )
    if not trusted:
        env.validate()
    return env
