"""The ROS 2 Python packages, imported only when a node starts.

The ``ros`` extra installs them from the package index (``ros-rclpy`` with the Fast DDS
middleware ``ros-rmw-fastrtps-cpp``, and the message packages). Those wheels carry
their shared libraries in ``site-packages/ros_*.libs``; their ``ros-wheels-bootstrapper``
puts them on ``LD_LIBRARY_PATH`` by re-executing the interpreter once at start-up
(a ``.pth`` file), so nothing needs sourcing.
"""

from __future__ import annotations

from types import SimpleNamespace

__all__ = ["RosUnavailable", "import_ros", "ros_available"]


class RosUnavailable(ImportError):
    """The ROS 2 packages are missing or cannot load."""


def import_ros() -> SimpleNamespace:
    """rclpy and the message types the nodes use (raises :class:`RosUnavailable`)."""
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Path
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
    except ImportError as exc:
        raise RosUnavailable(
            f"ROS 2 is not available ({exc}); install it with pip install 'gvsearch[ros]'"
        ) from None
    return SimpleNamespace(
        rclpy=rclpy,
        PoseStamped=PoseStamped,
        Twist=Twist,
        Path=Path,
        String=String,
        QoSProfile=QoSProfile,
        ReliabilityPolicy=ReliabilityPolicy,
        SingleThreadedExecutor=SingleThreadedExecutor,
    )


def ros_available() -> bool:
    try:
        import_ros()
    except RosUnavailable:
        return False
    return True
