"""An independent witness: every ``/<robot>/pose`` as heard on ROS 2, and how close bodies came.

    python -m ros2_edge.recorder --robots r0 --robots r1 --out poses.json  (until SIGTERM)

A plain rclpy subscriber that shares no code with the robots: it records each pose's stamp
and position, and :meth:`Recorder.closest` finds the smallest distance between two
robots' reported positions (each robot's poses interpolated at the other's stamps). The
ROS 2 tests and the benchmark judge the fleet by it.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from fleet.cli import config_or_exit

Sample = tuple[float, float, float]


class RecorderConfig(BaseModel):
    """What to record."""

    robots: list[str] = Field(description="robot names (their namespaces)")
    out: str | None = Field(default=None, description="write the poses here (JSON)")


class Recorder:
    """Every pose of ``robots``: (stamp, x, y) per robot, in arrival order."""

    def __init__(self, robots: list[str]) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("pose_recorder", context=self.ctx)
        self.poses: dict[str, list[Sample]] = {r: [] for r in robots}
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)  # type: ignore[no-untyped-call]
        for r in robots:
            self.node.create_subscription(PoseStamped, f"/{r}/pose", self._handler(r), qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.ex.spin()
        except Exception:  # noqa: BLE001 - shut down under the spin
            pass

    def _handler(self, robot: str) -> Any:
        return lambda m: self._got(robot, m)

    def _got(self, robot: str, m: Any) -> None:
        s, p = m.header.stamp, m.pose.position
        self.poses[robot].append((s.sec + s.nanosec * 1e-9, float(p.x), float(p.y)))

    def closest(self) -> tuple[float, str, str, float]:
        """The smallest distance between two robots' reported poses: (distance, robot,
        robot, stamp); inf if no two robots were heard at the same time."""
        best = (math.inf, "", "", 0.0)
        names = sorted(r for r in self.poses if len(self.poses[r]) > 1)
        arr = {r: np.array(sorted(self.poses[r])) for r in names}
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                pa, pb = arr[a], arr[b]
                t = pa[:, 0][(pa[:, 0] >= pb[0, 0]) & (pa[:, 0] <= pb[-1, 0])]
                if not len(t):
                    continue
                dx = np.interp(t, pa[:, 0], pa[:, 1]) - np.interp(t, pb[:, 0], pb[:, 1])
                dy = np.interp(t, pa[:, 0], pa[:, 2]) - np.interp(t, pb[:, 0], pb[:, 2])
                d = np.hypot(dx, dy)
                k = int(np.argmin(d))
                if d[k] < best[0]:
                    best = (float(d[k]), a, b, float(t[k]))
        return best

    def close(self) -> None:
        """Stop recording."""
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()  # type: ignore[no-untyped-call]
        self.ctx.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    """``python -m ros2_edge.recorder``: record until stopped, then say how close bodies came."""
    cfg = config_or_exit(RecorderConfig, "ros2_edge.recorder", __doc__, argv)
    if cfg is None:
        return 2
    rec = Recorder(cfg.robots)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print("recorder: ready", file=sys.stderr, flush=True)
    stop.wait()
    rec.close()
    d, a, b, t = rec.closest()
    n = sum(len(p) for p in rec.poses.values())
    print(json.dumps({"poses": n, "closest_m": d, "pair": [a, b], "at": t}), flush=True)
    if cfg.out:
        with open(cfg.out, "w") as f:
            json.dump(rec.poses, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
