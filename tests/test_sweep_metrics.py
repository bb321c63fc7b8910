"""First touch vs at rest: the metric, its sweep columns, and --planner in the sweep."""

from __future__ import annotations

import pytest

from evaluation.sweep import TASK_COLUMNS, RunSpec, group, ref_row, run_one
from planner.trajectory import Trajectory
from simulator.metrics import first_touch


def test_first_touch_is_exact_and_before_rest():
    # at the goal (2, 0) at t = 2, away to (3, 0), back at t = 9
    tr = Trajectory([(0, 0, 0), (2, 2, 0), (3, 3, 0), (8, 3, 0), (9, 2, 0)])
    assert first_touch(tr, (2.0, 0.0), 0.0) == pytest.approx(2.0)
    assert first_touch(tr, (2.0, 0.0), 2.5) == pytest.approx(9.0)
    assert tr.arrival_time == 9.0
    # passing through a goal in the middle of a straight piece counts too
    assert first_touch(Trajectory([(0, 0, 0), (4, 4, 0)]), (1.0, 0.0), 0.0) == pytest.approx(1.0)
    assert first_touch(Trajectory([(0, 0, 0), (4, 4, 0)]), (1.0, 1.0), 0.0) is None


@pytest.mark.parametrize("planner", ["terp", "terp-ref", "sipp"])
def test_sweep_writes_touch_and_rest_columns(planner):
    spec = RunSpec("hall", "cobra", 4, 1, 0.65, planning_cost="zero", planner=planner)
    run = run_one(spec)
    assert not run["error"] and run["summary"]["success"]
    tasks = run["tasks"]
    # every field of a task row has its column in tasks.csv (a "cancelled" field without
    # one made `cobra bench sweep` end in a traceback after its last run)
    assert tasks and all(set(t) <= set(TASK_COLUMNS) for t in tasks)
    assert all(t["touch_prolongation"] <= t["travel_prolongation"] + 1e-9 for t in tasks)
    row = ref_row(run)
    assert row["planner"] == planner and row["avgProlongT"] <= row["avgProlongR"]
    (g,) = group([run])
    assert g["planner"] == planner
    assert g["mean_touch_prolongation_s"] <= g["mean_travel_prolongation_s"] + 1e-9
