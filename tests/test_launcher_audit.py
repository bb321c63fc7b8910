"""Issue 29's audit of ``deploy/local.py`` as a new operator meets it, without starting a
fleet: ``--no-dispatch`` says there is no task stream and counts what the robots were
sent, a ``fleet ready`` line, readable rejections, ``--help`` for every option, no empty
run folder after a refused start, and a site that is not well-formed refused (or, forced,
warned about) and named by its file."""

from __future__ import annotations

import asyncio
import json
import re
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from deploy import local
from fleet.clock import SharedClock
from fleet.messages import Event
from planner.builtin import builtin
from planner.envfile import save_env_json
from planner.envjson import load_environment


def test_no_dispatch_counts_what_was_sent_and_says_when_the_fleet_is_ready(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # it printed "tasks done 10/20" of a stream it never sends, and no "fleet ready"
    a = local.parse(["--no-dispatch", "--robots", "2", "--timeout", "1", "--port", "7999"])
    joined = asyncio.Event()
    joined.set()
    disp = SimpleNamespace(joined={"r0", "r1"}, all_joined=joined)
    kids = SimpleNamespace(dead=lambda: [], logdir=Path("."))
    counts = {"accepted": 3, "rejected": 1, "arrived": 2, "cancelled": 0}
    clock = SharedClock(time.time() - 0.4, 1.0)  # past --timeout after two turns
    status = asyncio.run(local.follow(a, kids, disp, counts, clock, "tcp/127.0.0.1:7999", 0.0))
    out = capsys.readouterr().out
    assert status == "done", out
    lines = out.splitlines()
    assert lines[0].endswith("joined 2/2  tasks accepted 3, done 2, rejected 1, cancelled 0")
    assert re.fullmatch(
        r"fleet ready: 2/2 robots joined after [\d.]+ s; send tasks: cobra task put r0 GOAL "
        r"--connect tcp/127.0.0.1:7999 --fleet demo",
        lines[1],
    ), lines
    assert lines[-1] == "cobra fleet: --timeout 1 s reached, stopping"
    assert "/8" not in out and "/0" not in out  # no total of tasks never sent


def test_the_header_of_a_run_without_dispatch_promises_no_tasks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_children(*_: object, **__: object) -> str:
        raise RuntimeError("no children in this test")

    monkeypatch.setattr(local, "spawn_fleet", no_children)
    args = ["--no-dispatch", "--robots", "2", "--env", "hall", "--logdir", str(tmp_path)]
    assert local.main(args) == 1
    out = capsys.readouterr().out
    assert out.startswith("cobra fleet: 2 robots on hall, no task stream (--no-dispatch), ")
    assert "tasks each" not in out


def test_a_rejection_without_a_task_id_reads_as_such() -> None:
    ev = Event(robot="r2", kind="rejected", t=1.0, reason="bad task: malformed JSON")
    assert local.rejected_line(ev) == "r2 rejected a task: bad task: malformed JSON"  # not None
    ev = Event(robot="r2", kind="rejected", t=1.0, task_id="t7", reason="goal 'E999' is not …")
    assert local.rejected_line(ev) == "r2 rejected task t7: goal 'E999' is not …"


def test_every_option_of_the_launcher_has_help_text(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        local.parse(["--help"])
    text = capsys.readouterr().out
    options = text[text.index("options:") :]
    for flag in re.findall(r"^  (--[\w-]+)", options, re.M):
        entry = re.search(rf"^  {flag}\b.*?(?=^  -|\Z)", options, re.M | re.S)
        assert entry is not None and len(entry.group(0).split()) > 2, f"{flag} has no help"
    for flag in ("--env", "--robots", "--tasks", "--speed"):  # the four the audit found bare
        assert re.search(rf"^  {flag} \w+\s+\w", options, re.M), flag


@pytest.mark.parametrize(
    "bad", [["--robots", "999"], ["--fleet", "a.b"], ["--env", "nope"], ["--speed", "0"]]
)
def test_a_refused_start_leaves_no_empty_run_folder(
    bad: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert local.main([*bad, "--port", "0"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def _ill_formed(path: Path) -> Path:
    """The built-in hall exported (it still says ``hall`` inside) with one endpoint moved
    next to another: 318 pairs can no longer be joined past parked robots."""
    save_env_json(builtin("hall"), path)
    d = json.loads(path.read_text())
    x, y = d["vertices"][d["endpoints"]["E0"]]
    d["vertices"][d["endpoints"]["E107"]] = [x + 0.9, y]
    path.write_text(json.dumps(d))
    return path


def test_a_site_that_is_not_well_formed_is_refused_named_by_its_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # it ran at the default margin (0) without a word, and called it "hall"
    site = _ill_formed(tmp_path / "my-site.json")
    runs = tmp_path / "runs"
    runs.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(runs))
    assert local.main(["--env", str(site), "--robots", "2", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "local.py: error: my-site.json is not well-formed for robots of radius 0.5 m: 318 "
        f"endpoint pairs cannot be joined past parked robots; cobra env check {site} says "
        "which; --allow-ill-formed runs it"
    )
    assert list(runs.iterdir()) == []
    env = load_environment(str(site))
    assert env.name == "hall"  # what the file says inside; the launcher names the file
    forced = local.checked_site(env, 0.0, "my-site.json", str(site), allow=True)
    assert forced.robot.radius == 0.5
    warning = capsys.readouterr().err.strip()
    assert warning.startswith("local.py: WARNING: my-site.json is not well-formed for robots")
    assert local.site_label(str(site)) == "my-site.json" and local.site_label("hall") == "hall"
