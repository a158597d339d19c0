"""Decentralized agents as ROS 2 nodes (``gvsearch ros2``); rclpy is imported lazily."""

from ._codec import decode, encode
from ._env import RosUnavailable, ros_available
from ._node import NodeConfig, RobotNode, run_robot, run_robots

__all__ = [
    "NodeConfig",
    "RobotNode",
    "RosUnavailable",
    "decode",
    "encode",
    "ros_available",
    "run_robot",
    "run_robots",
]
