"""Issue 29's audit of the operator's path (README and docs/DEPLOY.md followed literally):
each item that can be checked without a live fleet, one test each (the live ones are in
test_zenoh_tasks.py and test_deploy_docs.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from agents.robot import RobotConfig, RobotNode
from fleet.messages import Task

EP = {"E1": (0.0, 0.0), "E2": (10.0, 0.0)}


@pytest.mark.parametrize("tid", ["x/y*z", "a b", "$*", "@adv", "q?", "h#1", ""])
def test_a_task_id_that_is_no_key_chunk_is_refused_where_tasks_are_taken(tid: str) -> None:
    # such an id was accepted, but tasks/<id> then could not be queried nor cancelled
    with pytest.raises(ValidationError, match="task id"):
        Task(goal="E2", task_id=tid)
    node = RobotNode("a", EP, "E1", RobotConfig(), 0.0, genesis=True, peers=("a",), roster=("a",))
    node.start(0.0)
    answer, _ = node.submit(Task.model_construct(goal="E2", task_id=tid).model_dump_json()
                            .encode(), 1.0)  # fmt: skip
    assert answer["accepted"] is False and "task id" in answer["reason"], answer
    assert "\n" not in answer["reason"]


def test_key_safe_task_ids_are_still_taken() -> None:
    for tid in ("r3-63e43a", "t2", "order.17_b", "x@y"):
        assert Task(goal="E2", task_id=tid).task_id == tid


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Json5Err" not in err and ".cargo" not in err, err
    return err


@pytest.mark.parametrize(
    "entry",
    ["cobra task", "cobra fleet", "cobra view", "agent", "world", "router", "launcher"],
)
def test_a_bad_endpoint_is_one_line_wherever_connect_is_taken(
    entry: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # it was Zenoh's Json5Err with the path of its Rust build
    bad = "garbage"
    if entry.startswith("cobra"):
        from cobra_cli.main import main

        sub = {"cobra task": ["task", "status", "x"], "cobra fleet": ["fleet", "remove", "r1"],
               "cobra view": ["view"]}[entry]  # fmt: skip
        assert main([*sub, "--connect", bad]) == 2
    elif entry == "agent":
        from agents.process import main as agent

        assert agent(["--id", "r1", "--start", "E1", "--connect", bad, "--epoch", "1"]) == 2
    elif entry == "world":
        from simulator.world import main as world

        assert world(["--connect", bad, "--epoch", "1"]) == 2
    elif entry == "router":
        from deploy.router import main as router

        assert router(["--listen", "tcp/127.0.0.1:0", "--connect", bad]) == 2
    else:
        from deploy.local import parse

        with pytest.raises(SystemExit) as ended:
            parse(["--connect", bad])
        assert ended.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]  # after argparse's usage
        assert err.endswith(f"--connect: endpoint {bad!r} is not PROTOCOL/ADDRESS "
                            "(e.g. tcp/127.0.0.1:7447)"), err  # fmt: skip
        return
    assert f"endpoint {bad!r} is not PROTOCOL/ADDRESS" in _one_line(capsys)


def test_a_secured_router_refusing_a_client_says_what_is_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # it said only "Unable to connect to any of [Single(tls/...)]!"
    import zenoh

    from cobra_cli.main import main
    from deploy.certs import init
    from fleet.acl import CERTS_ENV
    from fleet.bus import listening
    from fleet.links import router_config

    monkeypatch.setenv(CERTS_ENV, "")  # the undo deletes what main() sets below
    monkeypatch.delenv(CERTS_ENV)
    certs = tmp_path / "certs"
    init(certs, "demo", ["r0"], ["operator"])
    router = zenoh.open(router_config(["tls/127.0.0.1:0"], secure=certs))
    try:
        (where,) = listening(router)
        assert main(["task", "status", "x", "--connect", where, "--timeout", "1"]) == 2
        err = _one_line(capsys)
        assert f"cannot connect to {where}: something listens at {where} but took no " in err
        want = f"set ${CERTS_ENV}=DIR (or give --secure DIR), DIR holding ca.crt and operator"
        assert want in err, err
        other = tmp_path / "other"  # certificates of another fleet's CA
        init(other, "demo", ["r0"], ["operator"])
        assert main(["task", "status", "x", "--connect", where, "--secure", str(other)]) == 2
        err = _one_line(capsys)
        assert f"took no TLS session as 'operator' with {other / 'operator.crt'}" in err, err
    finally:
        router.close()  # type: ignore[no-untyped-call]
    port = where.rsplit(":", 1)[1]
    monkeypatch.delenv(CERTS_ENV, raising=False)
    assert main(["task", "status", "x", "--connect", f"tcp/127.0.0.1:{port}"]) == 2
    assert _one_line(capsys).endswith(f"no router listens at tcp/127.0.0.1:{port}")
