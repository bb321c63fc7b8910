"""Live view: state from Zenoh payloads, the HTTP endpoints, and moving robots in Chromium."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import msgpack
import pytest

from fleet.keys import Keys
from fleet.recording import read_recording
from planner.builtin import builtin
from tests.chromium import find_chromium, run_chromium
from viz.live import LiveView

ROOT = Path(__file__).resolve().parents[1]


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, b""


def test_state_from_payloads_and_http_endpoints():
    view = LiveView(builtin("warehouse"))
    subs: dict[str, object] = {}
    view.attach(lambda key, h: subs.__setitem__(key, h), Keys("demo"))
    assert set(subs) == {
        "cobra/demo/world/poses",
        "cobra/demo/robots/*/trajectory",
        "cobra/demo/robots/*/events",
        "cobra/demo/monitor/alerts",
        "cobra/demo/token/log/*",
        "cobra/demo/robots/*/progress",
    }
    traj = {"robot": "r2", "t_commit": 0.0, "departure": 1.0, "radius": 0.4,
            "knots": [[1.0, 0.0, 0.0], [5.0, 4.0, 0.0]]}  # fmt: skip
    view.on_trajectory("k", msgpack.packb(traj))
    view.on_poses("k", msgpack.packb({"t": 2.0, "poses": {"r2": [1.0, 0.0], "r10": [7.0, 7.0]}}))
    view.on_event(
        "k", json.dumps({"robot": "r10", "kind": "accepted", "t": 1, "goal": "E3"}).encode()
    )
    view.on_alert("k", json.dumps({"kind": "collision", "t": 1.5, "robots": ["r2"]}).encode())
    view.on_token_log("k", msgpack.packb({"robot": "r2", "kind": "grant", "t": 1.9}))
    view.on_poses("k", b"\xc1garbage")
    view.on_trajectory("k", msgpack.packb({"robot": "r3", "knots": []}))
    assert view.bad == 2
    s = view.snapshot()
    r2, r10 = s["robots"]
    assert (r2["id"], r2["r"], r2["alert"], r2["goal"]) == ("r2", 0.4, True, [4.0, 0.0])
    assert r2["holder"] and not r10["holder"]
    assert r2["path"] == [[1.0, 0.0], [4.0, 0.0]]
    assert r10["waiting"] and r10["waitGoal"] is not None and r10["path"] is None
    assert s["queue"] == 1 and s["total"] == 1 and s["t"] == 2.0
    assert r2["late"] is None and r10["late"] is None
    view.on_progress("k", msgpack.packb({"robot": "r2", "t": 2.0, "waiting_for": ["r10"]}))
    view.on_progress("k", msgpack.packb({"robot": "r10", "t": 2.0, "stopped": True}))
    assert [r["late"] for r in view.snapshot()["robots"]] == ["yield", "stop"]
    view.on_progress("k", msgpack.packb({"robot": "r2", "t": 2.5, "waiting_for": []}))
    assert view.snapshot()["robots"][0]["late"] is None
    url = view.start(0)
    try:
        code, body = get(url)
        assert code == 200 and b"FleetView" in body
        code, body = get(url + "state.json")
        assert code == 200 and json.loads(body)["robots"][0]["id"] == "r2"
        code, body = get(url + "env.json")
        assert json.loads(body)["name"] == "warehouse"
        assert get(url + "nope")[0] == 404
    finally:
        view.stop()


def markers(dom: str) -> dict[str, tuple[float, float]]:
    """Robot markers in a dumped DOM: id -> (x, y)."""
    found = re.findall(r'data-robot="(\w+)"[^>]*data-x="([-\d.]+)" data-y="([-\d.]+)"', dom)
    return {r: (float(x), float(y)) for r, x, y in found}


@pytest.mark.integration
def test_live_page_shows_moving_robots_during_a_real_run(tmp_path):
    if find_chromium() is None:
        pytest.skip("chromium is not installed (apt-get install chromium): browser test skipped")
    fleet = f"v{os.getpid()}"
    rec = tmp_path / "run.cobra"
    cmd = [
        sys.executable, str(ROOT / "deploy" / "local.py"), "--env", "warehouse", "--robots", "4",
        "--tasks", "1", "--speed", "4", "--seed", "2", "--first-delay", "2", "--port", "0",
        "--fleet", fleet, "--view", "--view-port", "0", "--record", str(rec),
        "--logdir", str(tmp_path / "logs"),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        line = ""
        while "live view:" not in line:
            line = proc.stdout.readline()
            assert line, "deploy/local.py ended before printing the live view URL"
        url = line.split("live view:", 1)[1].strip()  # the server took a free port
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/", url), url
        # wait (over HTTP) until the fleet is up and somebody is on the move
        end = time.time() + 60
        while time.time() < end:
            s = json.loads(get(url + "state.json")[1])
            if len(s["robots"]) == 4 and any(r["path"] for r in s["robots"]):
                break
            time.sleep(0.3)
        else:
            pytest.fail(f"no robot moved within 60 s: {s}")
        # the browser: every robot drawn, and markers move between two loads of the page
        first = run_chromium(url, budget_ms=1500)
        before = markers(first.dom)
        assert sorted(before) == ["r0", "r1", "r2", "r3"], first.dom[-2000:]
        assert first.console == [], first.console
        assert 'id="fleet-stop"' in first.dom  # the launcher's view is the acting console
        board = json.loads(get(url + "board.json")[1])
        assert board["mode"]["operator"] and board["robots"], board  # acting, and filled
        moved = 0.0
        for _ in range(5):
            time.sleep(0.8)
            after = markers(run_chromium(url, budget_ms=1500).dom)
            assert sorted(after) == sorted(before)
            moved = max(((after[r][0] - p[0]) ** 2 + (after[r][1] - p[1]) ** 2) ** 0.5
                        for r, p in before.items())  # fmt: skip
            if moved > 0.2:
                break
        assert moved > 0.2, f"robot markers did not move: {before} -> {after}"
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out[-3000:]
    recording = read_recording(rec)
    assert recording.source == "fleet" and recording.env == "warehouse"
    assert {c.robot for c in recording.commits} == {"r0", "r1", "r2", "r3"}
    assert sum(e.kind == "arrived" for e in recording.events) == 4
    assert any(g.kind == "grant" for g in recording.token)
