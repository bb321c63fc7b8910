"""Replay: the frame rule, GIF/PNG/HTML output, the timeline's highlights, HTML in Chromium."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from PIL import Image

from cobra_cli import viz_cmd
from cobra_cli.main import main
from evaluation.fastsim import run_cobra
from fleet.messages import Alert, Event, TokenLog, TrajectoryMsg
from fleet.recording import Recorder, Recording, write_recording
from planner.builtin import builtin
from simulator.runs import SimConfig
from tests.chromium import find_chromium, run_chromium
from viz.replay import ReplayError, frame_times
from viz.timeline import Timeline


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A short recorded run: hall, 4 robots, one task each."""
    env = builtin("hall")
    rec = Recorder("hall", env.name, "fastsim", {})
    cfg = SimConfig(
        robots=4, seed=5, tasks_per_robot=1, planning_cost="zero", first_task_max_delay=4.0
    )
    cfg.record = rec
    run_cobra(env, cfg)
    rec.add(Alert(kind="collision", t=6.0, robots=["r1"], detail="injected for the test"))
    return write_recording(tmp_path_factory.mktemp("rec") / "run.cobra", rec.finish(0.0))


def test_frame_rule():
    assert len(frame_times(0, 10, 4, 10)) == 25
    assert len(frame_times(0, 10.1, 4, 10)) == math.ceil(10.1 / 4 * 10) == 26
    ts = frame_times(5, 6, 0.5, 8)
    assert len(ts) == 16 and ts[0] == 5 and ts[1] == pytest.approx(5 + 0.5 / 8)
    with pytest.raises(ReplayError):
        frame_times(3, 3, 4, 10)


def test_gif_has_the_expected_frame_count(run, tmp_path, capsys):
    out = tmp_path / "run.gif"
    args = ["replay", str(run), "--out", str(out), "--from", "0", "--to", "13", "--width", "400"]
    assert main([*args, "--speed", "4", "--fps", "10"]) == 0, capsys.readouterr().err
    with Image.open(out) as im:
        assert im.n_frames == math.ceil(13 / 4 * 10) == 33
        assert im.info["duration"] == 100 and im.size[0] == 400
    assert "33 frames" in capsys.readouterr().out


def test_png_frame_and_user_errors(run, tmp_path, capsys, monkeypatch):
    png = tmp_path / "f.png"
    assert main(["replay", str(run), "--out", str(png), "--frame", "8"]) == 0
    with Image.open(png) as im:
        assert im.size[0] == 800 and im.mode == "P"
    capsys.readouterr()
    monkeypatch.setattr(viz_cmd.shutil, "which", lambda name: None)
    assert main(["replay", str(run), "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err
    assert "MP4 needs ffmpeg" in err and err.count("\n") == 1
    assert main(["replay", str(run), "--out", str(tmp_path / "a.avi")]) == 2
    assert main(["replay", str(run), "--out", str(tmp_path / "a.gif"), "--from", "9", "--to", "2"])
    assert "empty time range" in capsys.readouterr().err


def test_mp4_when_ffmpeg_is_there(run, tmp_path):
    if shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None:
        pytest.skip("ffmpeg is not installed: MP4 output not tested (GIF and HTML are)")
    out = tmp_path / "run.mp4"
    assert main(["replay", str(run), "--out", str(out), "--to", "5", "--width", "300"]) == 0
    probe = subprocess.run(
        ["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
         "stream=nb_read_frames", "-of", "csv=p=0", str(out)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert int(probe.stdout.strip()) == math.ceil(5 / 4 * 10)


def test_timeline_highlights():
    rec = Recording(env="hall", env_name="hall", radii={"r0": 0.5, "r1": 0.3}, t_end=20.0)

    def commit(robot: str, t: float, knots: list[tuple[float, float, float]]) -> TrajectoryMsg:
        return TrajectoryMsg(robot=robot, t_commit=t, departure=t, radius=0.5, knots=knots)

    rec.commits = [
        commit("r0", 0.0, [(0.0, 0.0, 0.0)]),
        commit("r0", 4.0, [(5.0, 0.0, 0.0), (10.0, 5.0, 0.0)]),
        commit("r1", 1.0, [(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)]),
    ]
    rec.events = [
        Event(robot="r0", kind="accepted", t=2.0, task_id="a", goal="E1"),
        Event(robot="r0", kind="planned", t=4.0, task_id="a"),
        Event(robot="r0", kind="arrived", t=10.0, task_id="a"),
    ]
    rec.token = [
        TokenLog(robot="r0", kind="grant", t=3.0),
        TokenLog(robot="r0", kind="release", t=4.0),
    ]
    rec.alerts = [Alert(kind="collision", t=7.0, robots=["r1"])]
    tl = Timeline(rec, {"E1": (5.0, 0.0)}, flash_s=1.0)
    f = tl.frame(0.5)
    assert [r.robot for r in f.robots] == ["r0"]  # r1 has not committed yet
    f = tl.frame(2.5)
    r0 = f.robots[0]
    assert r0.waiting and not r0.holder and r0.wait_goal == (5.0, 0.0) and f.queue == 1
    assert f.robots[1].path.shape == (2, 2) and f.robots[1].goal == (10.0, 0.0)
    r0 = tl.frame(3.5).robots[0]
    assert r0.waiting and r0.holder and tl.frame(3.5).queue == 0
    f = tl.frame(7.5)
    assert (f.robots[0].x, f.robots[0].y) == pytest.approx((2.5, 0.0))
    assert not f.robots[0].waiting and f.robots[1].alert and f.alerts
    f = tl.frame(12.0)
    assert f.done == 1 and f.total == 1 and not f.alerts and f.robots[0].goal is None


def test_html_is_self_contained(run, tmp_path):
    out = tmp_path / "run.html"
    assert main(["replay", str(run), "--out", str(out)]) == 0
    text = out.read_text()
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", text))
    assert urls <= {"http://www.w3.org/2000/svg"}, urls  # a namespace name, never fetched
    assert '<script type="application/json" id="data">' in text


@pytest.mark.integration
def test_html_plays_in_headless_chromium_without_console_errors(run, tmp_path):
    if find_chromium() is None:
        pytest.skip("chromium is not installed (apt-get install chromium): browser test skipped")
    out = tmp_path / "run.html"
    assert main(["replay", str(run), "--out", str(out), "--speed", "8"]) == 0
    page = run_chromium(out.as_uri(), budget_ms=3000)
    assert page.console == [], page.console  # the page logs nothing: any message is an error
    assert 'data-ready="1"' in page.dom, page.stderr[-2000:]
    assert len(re.findall(r'<g class="robot"', page.dom)) == 4
    # paused at a given time, the browser draws the robots where the Python timeline has them
    paused = run_chromium(out.as_uri() + "#t=9.5", budget_ms=500)
    assert paused.console == [], paused.console
    assert 'data-t="9.500"' in paused.dom
    drawn = {
        m[0]: (float(m[1]), float(m[2]))
        for m in re.findall(
            r'data-robot="(\w+)"[^>]*data-x="([-\d.]+)" data-y="([-\d.]+)"', paused.dom
        )
    }
    from fleet.recording import read_recording

    frame = Timeline(read_recording(run)).frame(9.5)
    assert drawn.keys() == {r.robot for r in frame.robots}
    for r in frame.robots:
        assert drawn[r.robot] == pytest.approx((r.x, r.y), abs=2e-3)
    assert re.search(
        r'data-robot="r1"[^>]*data-state="alert"',
        run_chromium(out.as_uri() + "#t=6.5", budget_ms=500).dom,
    )


def test_replay_shows_progress_and_refuses_a_frame_outside_the_recording(run, tmp_path, capsys):
    # issue 29: a GIF took 14.5 s without a word, and --frame 9999 drew an empty picture
    out = tmp_path / "short.gif"
    assert main(["replay", str(run), "--out", str(out), "--to", "2", "--width", "200"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("short.gif: frame 1/5 (20%, ") and err[-1].startswith(
        "short.gif: frame 5/5 (100%, "
    ), err
    png = tmp_path / "late.png"
    assert main(["replay", str(run), "--out", str(png), "--frame", "9999"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cobra: error: --frame 9999 is outside the recording (0.0-"), err
    assert len(err.splitlines()) == 1 and not png.exists()
