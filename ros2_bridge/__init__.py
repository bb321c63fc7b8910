"""The fleet seen from ROS 2: ``cobra ros2 bridge``.

Joins a fleet's Zenoh network as an operator-side viewer and speaks ROS 2 on the other
side: the roadmap, robots, committed trajectories and goals as
``visualization_msgs/MarkerArray`` (for RViz), tasks from ROS 2 topics sent to the
robots as ``cobra task put`` sends them, and the robots' task events back.

* :mod:`ros2_bridge.config`: the bridge's pydantic config (the CLI is generated from it);
* :mod:`ros2_bridge.scene`: pure state and marker geometry (no rclpy, no Zenoh);
* :mod:`ros2_bridge.ros`: the only module that imports rclpy;
* :mod:`ros2_bridge.bridge`: the Zenoh side and the run loop.

Imports ``planner`` and ``fleet`` only; nothing of ours imports it but ``cobra_cli``
(lazily), so rclpy stays an optional extra.
"""
