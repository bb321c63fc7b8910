"""The project's environment JSON format: round trip and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner.envfile import load_env_json, save_env_json
from planner.environment import EnvError, Environment, RobotSpec, make_roadmap
from planner.envjson import load_environment


def small_env() -> Environment:
    rm = make_roadmap([(1.0, 1.0), (3.0, 1.0), (3.0, 3.0)], [(0, 1), (1, 2)])
    return Environment(
        name="tiny",
        boundary=[(0, 0), (5, 0), (5, 5), (0, 5)],
        obstacles=[[(4.0, 4.0), (4.5, 4.0), (4.5, 4.5)]],
        roadmap=rm,
        endpoints={"E0": 0, "E1": 2},
        robot=RobotSpec(radius=0.3, vmax=1.2),
    )


def test_round_trip(tmp_path):
    env = small_env()
    path = tmp_path / "tiny.json"
    save_env_json(env, path)
    back = load_env_json(path)
    assert back.name == env.name
    assert back.roadmap.names == env.roadmap.names
    assert np.allclose(back.roadmap.pos, env.roadmap.pos)
    assert np.array_equal(back.roadmap.edges, env.roadmap.edges)
    assert back.endpoints == env.endpoints
    assert back.robot == env.robot
    assert back.obstacles == env.obstacles
    assert load_environment(str(path)).endpoints == env.endpoints


def _write(tmp_path, data) -> str:
    p = tmp_path / "e.json"
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(p)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["endpoints"].update({"E9": "V77"}), "endpoint E9 .* not on the roadmap"),
        (lambda d: d.update({"vertices": {}, "edges": [], "endpoints": {}}), "roadmap is empty"),
        (
            lambda d: d.update({"boundary": [[0, 0], [5, 5], [5, 0], [0, 5]]}),
            "not a simple polygon",
        ),
        (lambda d: d.update({"colour": "red"}), "colour: Extra inputs"),
        (lambda d: d["edges"].append(["V0", "V9"]), "names a vertex"),
        (lambda d: d["robot"].update({"radius": -1}), "robot.radius"),
    ],
)
def test_bad_files(tmp_path, mutate, message):
    from planner.envfile import to_json_dict

    d = to_json_dict(small_env())
    mutate(d)
    with pytest.raises(EnvError, match=message):
        load_env_json(_write(tmp_path, d))


def test_malformed_json(tmp_path):
    with pytest.raises(EnvError, match=r"e.json: malformed JSON \(line 1"):
        load_env_json(_write(tmp_path, "{nope"))


def test_unknown_name():
    with pytest.raises(EnvError, match="not a built-in environment"):
        load_environment("atlantis")
