"""Issue 29's audit of the operator's path (README and docs/DEPLOY.md followed literally):
each item that can be checked without a live fleet, one test each (the live ones are in
test_zenoh_tasks.py and test_deploy_docs.py)."""

from __future__ import annotations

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
