"""The test robot's logic without ROS (ros2_edge/testbot.py); over ROS: test_ros2_fleet.py."""

from __future__ import annotations

import math

import ros2_edge.testbot as tb


def test_the_test_robot_drives_its_allowed_path_on_its_own_clock() -> None:
    bot = tb.Testbot(tb.TestbotConfig(robot="r3", v_max=1.0, noise=0.0))
    bot.on_allowed([(100.0, 0.0, 0.0), (102.0, 2.0, 0.0)])
    for k in range(300):
        bot.step(100.0 + 0.02 * k, 0.02)
    x, y, _ = bot.fix()
    assert math.dist((x, y), (2.0, 0.0)) < 0.03
    late = tb.Testbot(tb.TestbotConfig(robot="r3", v_max=1.0, noise=0.0, clock_offset=-5.0))
    late.on_allowed([(100.0, 0.0, 0.0), (102.0, 2.0, 0.0)])
    for k in range(100):  # its clock is 5 s behind: the plan has not started for it yet
        late.step(100.0 + 0.02 * k, 0.02)
    assert late.fix()[:2] == (0.0, 0.0)


def test_bad_options_are_one_line_errors(capsys) -> None:
    assert tb.main(["--robot", "no/slash"]) == 2
    assert "error" in capsys.readouterr().err
