"""What the bridge costs per robot (``python -m ros2_bridge.bench --robots 10 50``).

Feeds a :class:`ros2_bridge.scene.FleetScene` the payloads a fleet of N moving robots
sends (world poses at 10 Hz, each body's progress at 2 Hz, a new committed trajectory per
robot every 20 s) and publishes its markers through a real :class:`ros2_bridge.ros.RosSide`
at the bridge's rate, for ``--seconds`` of wall time; prints the process CPU time per
wall second and the resident memory. No Zenoh and no fleet, so the figure is the
bridge's own work, not the share of a CPU it gets on a loaded machine.
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import time

from fleet.messages import Poses, Progress, TrajectoryMsg
from fleet.wire import pack
from planner.envjson import load_environment
from ros2_bridge.scene import FleetScene


def run(robots: int, seconds: float, rate: float, env_name: str) -> tuple[float, float, int]:
    """(CPU s per wall s, peak RSS MiB, marker arrays) for ``robots`` moving robots."""
    from ros2_bridge.ros import RosSide

    env = load_environment(env_name)
    scene = FleetScene(env)
    ros = RosSide("map", "/cobra/markers", "/cobra/tasks", "/cobra/task_events",
                  on_task=lambda text: None, on_goal=lambda *a: None,
                  domain_id=random.randint(1, 200))  # fmt: skip
    rng = random.Random(1)
    names = env.endpoint_names
    pos = {f"r{i}": env.endpoint_position(names[i % len(names)]) for i in range(robots)}

    def commit(robot: str, t: float) -> None:
        x0, y0 = pos[robot]
        x1, y1 = env.endpoint_position(rng.choice(names))
        knots = [(t, x0, y0), (t + 10.0, (x0 + x1) / 2, y0), (t + 20.0, x1, y1)]
        scene.on_trajectory("k", pack(TrajectoryMsg(robot=robot, t_commit=t, departure=t,
                                                    radius=0.5, knots=knots)))  # fmt: skip
        pos[robot] = (x1, y1)

    for r in pos:
        commit(r, 0.0)
    t0 = time.monotonic()
    c0 = time.process_time()
    arrays, next_pose, next_markers, next_progress, next_commit = 0, t0, t0, t0, t0 + 20.0
    while (now := time.monotonic()) < t0 + seconds:
        t = now - t0
        if now >= next_pose:
            poses = {r: scene.trajs[r].position(t) for r in pos}
            scene.on_poses("k", pack(Poses(t=t, poses=poses)))
            next_pose += 0.1
        if now >= next_progress:
            for r in pos:
                scene.on_progress("k", pack(Progress(robot=r, t=t, left=1)))
            next_progress += 0.5
        if now >= next_commit:
            for r in pos:
                commit(r, t)
            next_commit += 20.0
        if now >= next_markers:
            for r in scene.robots:
                ros.watch_goals(r)
            ros.publish_markers(scene.markers())
            arrays += 1
            next_markers += 1.0 / rate
        time.sleep(max(0.0, min(next_pose, next_markers, next_progress) - time.monotonic()))
    cpu = (time.process_time() - c0) / (time.monotonic() - t0)
    ros.close()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return cpu, rss, arrays


def main(argv: list[str] | None = None) -> int:
    """Print one line per fleet size."""
    p = argparse.ArgumentParser(prog="python -m ros2_bridge.bench", description=__doc__)
    p.add_argument("--robots", type=int, nargs="+", default=[10, 50])
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rate", type=float, default=2.0)
    p.add_argument("--env", default="warehouse")
    a = p.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for n in a.robots:
        cpu, rss, arrays = run(n, a.seconds, a.rate, a.env)
        print(f"{n} robots on {a.env}: {100 * cpu:.1f}% of a core, peak RSS {rss:.0f} MiB, "
              f"{arrays} marker arrays in {a.seconds:g} s", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
