"""The operator console in a real browser, with real clicks, against a real secured fleet.

One fleet (four agents, world and monitor over a mutual-TLS router, speed 8) and one
``cobra view --secure`` serve every test of the module; headless Chromium is driven over
the DevTools protocol (:mod:`tests.cdp`): mouse presses at the centre of buttons, map
endpoints and robot markers, text typed into fields. The fleet's monitor must report no
collision at the end.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.chromium import find_chromium
from tests.fleetutil import ROOT, leftovers, unique

pytestmark = pytest.mark.integration

SPEED = 8.0
STARTS = {"r0": "E0", "r1": "E20", "r2": "E40", "r3": "E60"}
OPERATOR = "alice"


class Site:
    """The shared fleet, its certificates and the console's URL."""

    def __init__(self, tmp: Path) -> None:
        sys.path.insert(0, str(ROOT))
        from deploy.certs import init
        from deploy.local import Children, spawn_fleet, start_router_on
        from fleet.acl import CERTS_ENV

        self.fleet = unique("dash")
        self.certs = tmp / "certs"
        init(self.certs, self.fleet, list(STARTS), [OPERATOR])
        self._env = os.environ.get(CERTS_ENV)
        os.environ[CERTS_ENV] = str(self.certs)  # the router and every child: TLS
        self.kids = Children(tmp)
        self.report = tmp / "report.json"
        # the router first, then the view starts up while world, monitor and agents do
        self.connect = start_router_on(self.kids, "tls/127.0.0.1:0")
        self.view = subprocess.Popen(
            [sys.executable, "-m", "cobra_cli", "view", "--connect", self.connect, "--fleet",
             self.fleet, "--env", "warehouse", "--port", "0", "--secure", str(self.certs)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
        )  # fmt: skip
        spawn_fleet(
            self.kids, "warehouse", STARTS, self.connect, time.time(), SPEED, self.fleet,
            self.report, state_dir=tmp / "state", start_router=False,
        )  # fmt: skip
        assert self.view.stdout is not None
        line = self.view.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        assert m, f"cobra view said {line!r}"
        self.url = m.group(1)

    def board(self) -> dict[str, Any]:
        """The console's board.json, as the page reads it."""
        import urllib.request

        with urllib.request.urlopen(self.url + "board.json", timeout=5) as r:
            return dict(json.loads(r.read()))

    def wait_joined(self, timeout: float = 60.0) -> None:
        end = time.time() + timeout
        while time.time() < end:
            rows = self.board()["robots"]
            if len([r for r in rows if r["joined"]]) == len(STARTS):
                return
            dead = self.kids.dead()
            assert not dead, f"{dead} died: see {self.kids.logdir}"
            time.sleep(0.3)
        pytest.fail(f"the console saw only {self.board()['robots']} join")

    def monitor_report(self) -> dict[str, Any] | None:
        from fleet.acl import operator_name
        from fleet.bus import client_config, open_bus
        from fleet.keys import Keys

        async def ask() -> None:
            bus = await open_bus(client_config(OPERATOR, [self.connect]))
            try:
                bus.put(Keys(self.fleet).control_by(OPERATOR), b'{"cmd": "stop"}')
                end = time.time() + 20
                while not self.report.exists() and time.time() < end:
                    await asyncio.sleep(0.2)
            finally:
                bus.close()

        os.environ.setdefault("COBRA_OPERATOR", operator_name())
        if not self.report.exists():
            asyncio.run(ask())
        return json.loads(self.report.read_text()) if self.report.exists() else None

    def close(self) -> tuple[int | None, dict[str, Any] | None]:
        from fleet.acl import CERTS_ENV

        self.view.terminate()
        try:
            out, _ = self.view.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.view.kill()
            out, _ = self.view.communicate()
        report = self.monitor_report()
        self.kids.stop_all(grace=8.0)
        if self._env is None:
            os.environ.pop(CERTS_ENV, None)
        else:
            os.environ[CERTS_ENV] = self._env
        self.view_output = out
        return self.view.returncode, report


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    if find_chromium() is None:
        pytest.skip("chromium is not installed (apt-get install chromium): browser test skipped")
    s = Site(tmp_path_factory.mktemp("dashboard"))
    try:
        s.wait_joined()
        yield s
    finally:
        code, report = s.close()
        assert code == 0, s.view_output[-2000:]
        assert "Traceback" not in s.view_output, s.view_output[-3000:]
        assert not leftovers(s.fleet), leftovers(s.fleet)
        assert report is not None, "the monitor wrote no report"
        assert report["collisions"] == 0 and report["token_overlaps"] == 0, report["alerts"]


@pytest.fixture(scope="module")
def browser(site: Site) -> Iterator[Any]:
    from tests.cdp import Browser

    b = Browser()
    try:
        yield b
    finally:
        errors = list(b.console)
        b.close()
        assert errors == [], errors


def open_console(b: Any, site: Site, operator: str | None = OPERATOR) -> None:
    """The console page, acting as ``operator`` (typed into the page, then "act as"
    clicked) or read-only (None: loaded afresh, nobody named)."""
    here = b.eval("location.href") == site.url
    who = b.eval("document.getElementById('identity')?.textContent") if here else None
    if operator is not None and who == f"acting as {operator}":
        return  # the page of the previous test, logged in already
    if operator is None or who != "read-only viewer":
        b.goto(site.url)
        b.eval("sessionStorage.clear()")
        b.goto(site.url)
    b.wait("Number(document.body.dataset.board || 0) > 0 && "
           "document.querySelectorAll('#robots tbody tr').length === 4")  # fmt: skip
    if operator is not None:
        b.type("#as", operator)
        b.click("#login-btn")
        b.wait("document.body.dataset.canAct === '1'")


def message(b: Any, pattern: str, timeout: float = 12.0) -> str:
    """Wait for the page's answer line to match ``pattern``; the line."""
    js = f"new RegExp({json.dumps(pattern)}).test(document.getElementById('msg').textContent)"
    b.wait(js, timeout=timeout)
    return str(b.eval("document.getElementById('msg').textContent"))


def cell(table: str, key: str, i: int | None = None) -> str:
    """JavaScript: the text of cell ``i`` of row ``key`` of ``table`` (the whole row's
    text without ``i``), '' if there is no such row."""
    tr = f"document.querySelector('#{table} tr[data-key=\"{key}\"]')"
    return (
        f"({tr}?.children[{i}]?.textContent ?? '')"
        if i is not None
        else f"({tr}?.textContent ?? '')"
    )


def row(b: Any, table: str, key: str) -> list[str] | None:
    """The cells of the row ``key`` of table ``table`` (None: no such row)."""
    return b.eval(  # type: ignore[no-any-return]
        f"(() => {{ const tr = document.querySelector('#{table} tr[data-key=\"{key}\"]');"
        " return tr ? Array.from(tr.children).map(td => td.textContent) : null; })()"
    )


def submit(b: Any, robot: str, goals: list[str], pick: str = "map") -> str:
    """Pick ``robot`` by clicking its marker (``pick="table"``: its name in the robot
    table; ``robot="any"``, ``pick="button"``: the "any idle" button), click each goal on
    the map, click submit; the new task's id from the answer."""
    b.click("#task-clear")
    if pick == "map":
        b.click(f'g.robot[data-robot="{robot}"]')
    elif robot == "any":
        b.click("#task-any")
    else:
        b.click(f'#robots tr[data-key="{robot}"] td:first-child')
    b.wait(f"document.getElementById('task-robot').value === '{robot}'")  # "any": any idle
    for g in goals:
        b.click(f'circle[data-endpoint="{g}"]', over="svg#fleet")  # a path may cross it
    assert b.eval("document.getElementById('task-goals').value") == " ".join(goals)
    b.click("#task-submit")
    text = message(b, "accepted task|rejected|did not|no idle")
    m = re.search(r"accepted task (\S+)", text)
    assert m, text
    return m.group(1)


def marker_at(b: Any, robot: str) -> tuple[float, float]:
    """Where the map draws ``robot`` (m)."""
    xy = b.eval(f"(() => {{ const g = document.querySelector('g.robot[data-robot=\"{robot}\"]');"
                " return [Number(g.dataset.x), Number(g.dataset.y)]; })()")  # fmt: skip
    return float(xy[0]), float(xy[1])


def near(xy: tuple[float, float], endpoint: str, tol: float = 0.3) -> bool:
    from planner.builtin import builtin

    gx, gy = builtin("warehouse").endpoint_position(endpoint)
    return abs(xy[0] - gx) < tol and abs(xy[1] - gy) < tol


def wait_near(b: Any, robot: str, endpoint: str, timeout: float = 20.0) -> None:
    """Wait until the map draws ``robot`` at ``endpoint`` (its body is there)."""
    end = time.time() + timeout
    while not near(marker_at(b, robot), endpoint):
        assert time.time() < end, (robot, marker_at(b, robot), endpoint)
        time.sleep(0.2)


def test_dashboard_viewer_is_read_only(site: Site, browser: Any) -> None:
    open_console(browser, site, operator=None)
    assert browser.eval("document.getElementById('identity').textContent") == "read-only viewer"
    assert browser.eval("document.body.dataset.canAct") == "0"
    disabled = browser.eval(
        "Array.from(document.querySelectorAll('button.act')).map(e => e.disabled)"
    )
    assert disabled and all(disabled), disabled
    # the server refuses too, whatever the page sends: no identity, the viewer's, a stranger's
    post = (
        "(async (body) => { const r = await fetch('api/action', {method: 'POST', headers: "
        "{'Content-Type': 'application/json'}, body: JSON.stringify(body)}); "
        "return [r.status, (await r.json()).text]; })"
    )
    task = {"op": "task", "robot": "r0", "goals": ["E5"]}
    for extra in ({}, {"as": "viewer"}, {"as": "mallory"}):
        status, text = browser.eval(f"{post}({json.dumps(task | extra)})")
        assert status == 403, (extra, status, text)
        assert ("read-only" in text) or ("not an operator" in text), text
    # an unknown name typed in the page: one line, still read-only
    browser.type("#as", "mallory")
    browser.click("#login-btn")
    assert "not an operator" in message(browser, "mallory")
    assert browser.eval("document.body.dataset.canAct") == "0"
    assert site.board()["queue"] == []


def test_dashboard_submit_and_watch_to_arrival(site: Site, browser: Any) -> None:
    open_console(browser, site)
    # bad input is one line on the page, nothing is sent
    browser.type("#task-goals", "E999")
    browser.click("#task-submit")
    assert message(browser, "not an endpoint") == "goal 'E999' is not an endpoint of warehouse"
    tid = submit(browser, "r1", ["E17"])
    browser.wait(f"!!document.querySelector('#queue tr[data-key=\"{tid}\"]')"
                 f" || !!document.querySelector('#history tr[data-key=\"{tid}\"]')")  # fmt: skip
    # on its way: the robot table names the task; then it arrives and moves to the history
    browser.wait(f"(document.querySelector('#history tr[data-key=\"{tid}\"]') || "
                 "{textContent: ''}).textContent.includes('arrived')", timeout=40)  # fmt: skip
    cells = row(browser, "history", tid)
    assert cells is not None and cells[1:4] == ["r1", "E17", "arrived"], cells
    assert float(cells[5]) > float(cells[4]) > 0  # ended after it was accepted (fleet s)
    wait_near(browser, "r1", "E17")  # and the body is there


def test_dashboard_cancel_a_queued_task(site: Site, browser: Any) -> None:
    open_console(browser, site)
    first = submit(browser, "r2", ["E100"])
    second = submit(browser, "r2", ["E41"])  # waits behind the first
    browser.wait(f"!!document.querySelector('#queue tr[data-key=\"{second}\"] button.cancel')")
    browser.click(f'#queue tr[data-key="{second}"] button.cancel')
    assert message(browser, "cancel") == f"r2 cancelled task {second}"
    browser.wait(f"(document.querySelector('#history tr[data-key=\"{second}\"]') || "
                 "{textContent: ''}).textContent.includes('cancelled')")  # fmt: skip
    assert row(browser, "queue", second) is None
    # the first goes on
    cells = row(browser, "queue", first) or row(browser, "history", first)
    assert cells is not None and cells[3] in ("planned", "departed", "arrived"), cells


def late_of(b: Any, robot: str) -> str:
    """The robot table's late column of ``robot``."""
    cells = row(b, "robots", robot)
    return cells[5] if cells else ""


def test_dashboard_pause_a_robot_and_its_successors_wait(site: Site, browser: Any) -> None:
    open_console(browser, site)
    # r3 crosses the aisle at y 18.8 westwards; paused on its way, its body holds there
    a = submit(browser, "r3", ["E48"])
    browser.wait(f"{cell('queue', a, 3)} === 'departed'")
    browser.click('#robots tr[data-key="r3"] button.pause')
    assert message(browser, "r3 paused|did not").startswith("r3 paused")
    browser.wait("(document.querySelector('#robots tr[data-key=\"r3\"]') || {textContent: ''})"
                 ".textContent.includes('by robot')")  # fmt: skip
    # r1 parks at E52, on r3's way: planned after r3 passes there, it must let r3 go first
    submit(browser, "r1", ["E52"])
    browser.wait(f"{cell('robots', 'r1', 5)} === 'yields to r3'", timeout=30)
    browser.wait(f"{cell('robots', 'r3', 5)} === 'stopped'")  # its body stands
    held = marker_at(browser, "r3")
    time.sleep(0.6)  # five fleet seconds: r3 stands, r1 still waits short of E52
    assert late_of(browser, "r1") == "yields to r3"
    assert marker_at(browser, "r3") == held and not near(marker_at(browser, "r1"), "E52")
    assert row(browser, "history", a) is None, row(browser, "history", a)
    browser.click('#robots tr[data-key="r3"] button.pause')  # its label reads "resume" now
    assert message(browser, "r3 resumed|did not").startswith("r3 resumed")
    browser.wait(f"(document.querySelector('#history tr[data-key=\"{a}\"]') || "
                 "{textContent: ''}).textContent.includes('arrived')", timeout=40)  # fmt: skip
    wait_near(browser, "r3", "E48")
    wait_near(browser, "r1", "E52")


def test_dashboard_fleet_stop_resume_and_a_multi_stop_task(site: Site, browser: Any) -> None:
    open_console(browser, site)
    browser.click("#fleet-stop")
    assert message(browser, "fleet stopped|refused|no answer") == "fleet stopped: 4 of 4 robots"
    browser.wait("document.getElementById('fleet-state').textContent === 'stopped'")
    # a task given meanwhile is accepted and waits: r0 visits E1 then E3
    tid = submit(browser, "r0", ["E1", "E3"], pick="table")
    time.sleep(1.5)
    cells = row(browser, "queue", tid)
    assert cells is not None and cells[3] in ("accepted", "queued"), cells
    assert cells[2] == "E1 → E3", cells
    browser.click("#fleet-resume")
    assert message(browser, "fleet resumed|refused|no answer") == "fleet resumed: 4 of 4 robots"
    browser.wait(f"(document.querySelector('#history tr[data-key=\"{tid}\"]') || "
                 "{textContent: ''}).textContent.includes('arrived')", timeout=40)  # fmt: skip
    assert browser.eval("document.getElementById('fleet-state').textContent") == "running"
    # any idle robot: r0 now stands at E3, the nearest to E2 of the idle ones
    browser.wait(f"{cell('robots', 'r0', 1)} === 'idle'")
    tid = submit(browser, "any", ["E2"], pick="button")
    assert message(browser, "accepted").startswith(f"r0 accepted task {tid} to E2")


def test_dashboard_roster_add_and_remove(site: Site, browser: Any) -> None:
    open_console(browser, site)
    browser.type("#roster-robot", "r9")
    browser.type("#roster-at", "E126")
    browser.click("#roster-add")
    text = message(browser, r"roster: |refused|no robot", timeout=25)
    assert text.startswith("roster: add r9: members 5,"), text
    browser.wait("document.getElementById('roster').textContent.includes('r9')", timeout=10)
    # a member that never started: the table says it is silent
    browser.wait(f"{cell('robots', 'r9', 1)} === 'silent'")
    browser.click("#roster-add")  # again: refused at once, nothing sent
    assert (
        message(browser, "already") == "add r9: r9 is already a member of the fleet "
        "(5 members); nothing sent"
    )
    browser.click("#roster-remove")
    text = message(browser, r"roster: |refused|no robot", timeout=25)
    assert text.startswith("roster: remove r9: members 4,"), text
    browser.wait("!document.getElementById('roster').textContent.includes('r9')", timeout=10)
