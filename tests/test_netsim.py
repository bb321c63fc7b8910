"""The deployed robot (RobotNode) over the in-memory network: a fleet in one process."""

from __future__ import annotations

import subprocess
import sys

import pytest

from evaluation.fastsim import run_cobra
from fleet.recording import Recorder
from memnet.netsim import FaultError, Faults, NetSimConfig, run_netsim
from planner.envjson import load_environment
from simulator.runs import SimConfig


def test_fault_specs_are_read_and_bad_ones_get_one_line() -> None:
    f = Faults.parse("kill:0.05/8,blip:1.5s@0.2,freeze:0.1,loss:0.02,dup:0.1,delay:1-20ms")
    assert (f.kill, f.restart_after, f.blip, f.blip_for) == (0.05, 8.0, 0.2, 1.5)
    assert f.freeze == 0.1 and f.freeze_for == 3.0 and f.loss == 0.02 and f.duplicate == 0.1
    assert f.delay == (0.001, 0.02) and Faults.parse("") == Faults()
    assert Faults.parse("blip:2s").blip == 0.05
    assert (Faults.parse("split:4s@1").split, Faults.parse("split:4s").split_for) == (1.0, 4.0)
    for bad in ("kil:1", "kill:x", "loss:2", "blip:0s", "delay:5-1ms", "kill:-1", "split:x"):
        with pytest.raises(FaultError) as e:
            Faults.parse(bad)
        assert "\n" not in str(e.value)


def test_without_faults_the_fleet_does_what_the_fast_simulation_does() -> None:
    env = load_environment("warehouse")
    cfg = dict(robots=8, seed=3, tasks_per_robot=3, planning_cost="zero")
    fast = run_cobra(env, SimConfig(**cfg))  # type: ignore[arg-type]
    res, rep = run_netsim(env, NetSimConfig(**cfg))  # type: ignore[arg-type]
    assert res.success and res.collisions == 0 and rep.collisions == [] and rep.jumps == []
    assert len([t for t in res.tasks if t["arrival"] is not None]) == 24
    assert rep.handovers >= 24 and rep.kills == rep.blips == rep.regenerations == 0
    # the same task stream and planner; only the token's handovers take time now
    a = fast.summary()["mean_travel_prolongation_s"]
    b = res.summary()["mean_travel_prolongation_s"]
    assert abs(a - b) < 1.0


STORM = dict(robots=12, seed=5, tasks_per_robot=4, planning_cost="zero", max_time=400.0)
"""A fleet under a storm of faults: every robot killed about every two minutes (back 3 s
later) and cut off for a second as often."""


def _storm() -> tuple[object, object, Recorder]:
    env = load_environment("warehouse")
    record = Recorder("warehouse", env.name, "memnet", {})
    cfg = NetSimConfig(**STORM, faults=Faults.parse("kill:0.5/3,blip:1.0s@0.5"), record=record)  # type: ignore[arg-type]
    res, rep = run_netsim(env, cfg)
    return res, rep, record


def test_kills_and_blips_lose_no_task_and_every_executed_motion_is_judged() -> None:
    from planner.collision import check_all
    from planner.trajectory import Trajectory
    from simulator.metrics import executed_trajectories

    res, rep, record = _storm()
    assert rep.kills >= 10 and rep.blips >= 10 and rep.regenerations >= 1
    done = {t["task_id"] for t in res.tasks if t["arrival"] is not None}
    assert len(done) == 48  # the journals kept every accepted task across the kills
    # the judge saw exactly the motion the bodies executed (recomputed here from the record)
    parts: dict[str, list[Trajectory]] = {}
    starts = {}
    for c in record.rec.commits:  # every robot's parked start first, then its commits
        if c.robot not in starts:
            starts[c.robot] = tuple(c.knots[0][1:])
            parts.setdefault(c.robot, [])
        else:
            parts[c.robot].append(Trajectory(c.knots))
    final = {r: Trajectory.stationary(0, 0) for r in parts}
    executed = executed_trajectories(final, parts, starts)  # type: ignore[arg-type]
    assert check_all(executed, 0.5) == rep.collisions


def test_kills_and_blips_never_lead_to_a_collision() -> None:
    """Issue 13's regression: before the quorum token, this storm gave collisions (a
    regenerated token lacked r6's last two commits) and restarted robots that jumped."""
    _, rep, _ = _storm()
    assert rep.collisions == [] and rep.stale == [] and rep.jumps == []


def test_cobra_sim_over_memnet_from_the_command_line(tmp_path) -> None:
    def cobra(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "cobra_cli", "sim", "--env", "hall", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

    ok = cobra("--robots", "4", "--tasks", "2", "--network", "memnet", "--faults", "blip:1s@1")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "over the in-memory network" in ok.stdout and "blips" in ok.stdout
    bad = cobra("--robots", "4", "--network", "memnet", "--faults", "kill:lots")
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert "bad fault 'kill:lots'" in bad.stderr


def test_a_split_fleet_is_judged_too() -> None:
    env = load_environment("hall")
    cfg = NetSimConfig(
        robots=8, seed=2, tasks_per_robot=3, planning_cost="zero", max_time=300.0,
        faults=Faults.parse("split:4s@2"),
    )  # fmt: skip
    res, rep = run_netsim(env, cfg)
    assert rep.splits >= 3 and res.tasks  # the fleet was cut in halves, and went on
    assert res.collisions == len(rep.collisions) == 0 and rep.stale == []


def test_the_operator_cancels_tasks_and_asks_their_state_over_memnet() -> None:
    """Cancels travel to the robots' task keys (``cancel:P/S``: half the tasks, within 20 ms
    of their issue); each robot answers, cancels what is not committed yet, refuses the
    rest with a reason, and answers ``status`` with the state it says it is in."""
    from memnet.netsim import Fleet

    env = load_environment("warehouse")
    seen: list[Fleet] = []

    def setup(fleet: Fleet) -> None:
        seen.append(fleet)
        fleet.net.at(5.0, None, lambda: fleet.cancel("r1", "nope"))

    cfg = NetSimConfig(robots=8, seed=4, tasks_per_robot=3, planning_cost="zero",
                       max_time=400.0, faults=Faults.parse("cancel:0.5/0.02"))  # fmt: skip
    res, rep = run_netsim(env, cfg, setup=setup)
    (fleet,) = seen
    assert res.success and rep.collisions == [] and rep.stale == []
    assert rep.cancels == len(fleet.answers) and rep.cancels >= 8
    took = [a for a in fleet.answers if a.answer["cancelled"]]
    refused = [a for a in fleet.answers if not a.answer["cancelled"]]
    assert len(took) == rep.cancelled >= 2 and len(refused) >= 2
    assert any(a.answer["reason"] == "robot r1 has no task 'nope'" for a in refused)
    for a in took:  # the robot's own record says so, with when
        tid = a.answer["task_id"]
        (st,) = fleet.status(tid).values()
        assert st.robot == a.robot and st.state == "cancelled" and st.times["cancelled"] == a.t
        assert not [e for e in fleet.events if e.task_id == tid and e.kind == "departed"]
    for a in refused:
        if a.answer["task_id"] != "nope":  # committed already: it went on, and ended
            assert fleet.status(a.answer["task_id"])[a.robot].state == "arrived"
    assert fleet.status("nope") == {}
    done = [t for t in res.tasks if t["arrival"] is not None]
    assert len(done) == 24  # every cancelled task was replaced, as the dispatcher does
    assert len([t for t in res.tasks if t["cancelled"] is not None]) == rep.cancelled


def test_a_cancel_spec_is_read() -> None:
    f = Faults.parse("cancel:0.3/1.5")
    assert (f.cancel, f.cancel_within) == (0.3, 1.5) and Faults.parse("cancel:1").cancel == 1.0
    for bad in ("cancel:2", "cancel:0.5/0s", "cancel:x"):
        with pytest.raises(FaultError):
            Faults.parse(bad)


def test_storage_fault_specs_are_read() -> None:
    f = Faults.parse("powercut:2/1.5,lostdisk:1,sitecut:0.5,torn:3,nosync")
    assert (f.powercut, f.lostdisk, f.sitecut, f.torn, f.power_after) == (2.0, 1.0, 0.5, 3.0, 1.5)
    assert f.nosync and not Faults.parse("powercut:1").nosync
    with pytest.raises(FaultError) as e:
        Faults.parse("powercut:x")
    assert "\n" not in str(e.value)


def _storage_run(spec: str) -> object:
    from memnet.schedules import TOKEN

    cfg = NetSimConfig(robots=4, seed=1, tasks_per_robot=3, planning_cost="zero",
                       max_time=120.0, faults=Faults.parse(spec), token=TOKEN)  # fmt: skip
    return run_netsim(load_environment("hall"), cfg)[1]


def test_after_a_power_cut_the_robot_stays_where_its_body_halted() -> None:
    before = _storage_run("powercut:2/2,nosync")  # as before issue 25
    assert before.powercuts > 0 and before.jumps  # type: ignore[attr-defined]
    after = _storage_run("powercut:2/2")
    assert after.powercuts > 0 and after.interlocks > 0  # type: ignore[attr-defined]
    assert after.jumps == after.stale == after.overlaps == after.collisions == []  # type: ignore[attr-defined]


def test_every_robot_joins_at_boot_not_on_its_first_request_repeat() -> None:
    from token_protocol.actions import TokenConfig

    env = load_environment("warehouse")
    token = TokenConfig(regen_delay=0.3, request_repeat=10.0)
    cfg = NetSimConfig(robots=6, seed=1, tasks_per_robot=1, planning_cost="zero", token=token)
    fleets: list = []
    res, _ = run_netsim(env, cfg, setup=fleets.append)
    joins = [e.t for e in fleets[0].events if e.kind == "joined"]
    assert res.success and len(joins) == 6
    assert max(joins) < 1.0  # the requests sent at t = 0 are served at once (was: at 10 s)


def test_a_broadcast_arrives_as_its_copies_sent_one_by_one_would() -> None:
    from memnet.vnet import NetConfig, VirtualNet

    class OneByOne(VirtualNet):  # the broadcast as it was: one event per copy
        def broadcast(self, src, payload, deliver) -> None:  # type: ignore[no-untyped-def]
            for dst in self.hosts:
                if dst != src:
                    self.send(src, dst, payload, deliver)

    def run(cls: type[VirtualNet]) -> list[tuple[float, str, object]]:
        names = [f"h{i}" for i in range(7)]
        cfg = NetConfig(seed=4, drop=0.1, duplicate=0.2, reorder=0.1, delay=(0.001, 0.05))
        net = cls(names, cfg, 1.0)
        got: list[tuple[float, str, object]] = []

        def deliver(dst: str, payload: object) -> None:
            got.append((net.now, dst, payload))
            if payload == ("b", 0) and dst == "h3":  # a broadcast sent from a delivery
                net.broadcast(dst, ("echo", dst), deliver)

        net.freeze("h5", 0.01, 0.04)
        net.crash("h6", 0.03)
        for k in range(12):  # a link delivers in order: a copy may wait for one sent before
            net.at(k * 0.004, None, lambda k=k: net.broadcast(f"h{k % 2}", ("b", k), deliver))
            net.at(k * 0.005, None, lambda k=k: net.send("h1", "h4", ("s", k), deliver))
        net.run_until(1.0)
        return got

    new, old = run(VirtualNet), run(OneByOne)
    ties = len(new) - len({(t, dst) for t, dst, _ in new})
    assert len(new) > 60 and ties > 0 and new == old
