"""Skip ROS tests, with the reason, unless rclpy, launch_testing and a colcon-installed heli_lmi_ros exist."""

from __future__ import annotations

import pytest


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
