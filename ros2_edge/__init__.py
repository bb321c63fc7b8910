"""The ROS 2 edge: a robot's body over ROS 2 and the test robot that stands in for one.

The only package that imports ``rclpy`` (the optional extra ``[ros2]``); the modules that
need it import it when they run, so this package imports without ROS 2 installed.
"""
