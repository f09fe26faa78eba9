"""Skip ROS tests, with the reason, unless rclpy, launch_testing and a colcon-installed heli_lmi_ros exist.

Also keeps DDS on the loopback interface (the nodes a launch test starts inherit the environment)
wherever the caller has not chosen otherwise.
"""

from __future__ import annotations

import os

import pytest

#: Cyclone DDS on ``lo`` only, multicast off, the local host as the only peer.
LOOPBACK_CYCLONEDDS_URI = (
    '<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    '<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address="127.0.0.1"/></Peers>'
    "</Discovery></Domain></CycloneDDS>"
)


def loopback_dds() -> None:
    """Set the loopback-only DDS environment where it is unset."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS_URI)


def require_ros() -> None:
    """Call at module level of a launch test; skips the module when the ROS 2 graph cannot be run."""
    try:
        import launch_testing  # noqa: F401
        import launch_testing_ros  # noqa: F401
        import rclpy  # noqa: F401
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError as exc:
        pytest.skip(f"ROS 2 Jazzy not importable ({exc}); source /opt/ros/jazzy/setup.bash", allow_module_level=True)
    try:
        get_package_share_directory("heli_lmi_ros")
    except PackageNotFoundError:
        pytest.skip(
            "heli_lmi_ros is not in the ament index: colcon build it and source install/setup.bash",
            allow_module_level=True,
        )
    loopback_dds()


#: Why a test of the EventsExecutor is skipped where rclpy has none.
NO_EVENTS = "rclpy.experimental.EventsExecutor is not in this rclpy (it is from 7.1.4 on; Jazzy's 7.1.3 has none)"


def has_events_executor() -> bool:
    """Whether this rclpy has rclpy.experimental.EventsExecutor (rclpy >= 7.1.4; Jazzy's 7.1.3 has not)."""
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        return False
    return True
