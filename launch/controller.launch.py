"""A real vehicle's controller: synthesis, controller, reference (+ recorder), no plant.

The vehicle's own estimator publishes the state and its actuator interface takes the commands:
``odom_topic``, ``flapping_topic`` and ``cmd_topic`` remap them (defaults: the namespace's
``odom``, ``flapping``, ``cmd``).  The odometry may be NED/FRD or REP-103 ENU/FLU (README "Frames").
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from heli_lmi_ros.nodes.launching import common_arguments, heli_node, recorder


def generate_launch_description() -> LaunchDescription:
    """Describe synthesis, controller, reference and recorder, with the odom, flapping and cmd topics remappable."""
    remap = [(name, LaunchConfiguration(f"{name}_topic")) for name in ("odom", "flapping", "cmd")]
    return LaunchDescription(
        [
            *common_arguments(record_default="false"),
            DeclareLaunchArgument("odom_topic", default_value="odom", description="nav_msgs/Odometry state input"),
            DeclareLaunchArgument(
                "flapping_topic", default_value="flapping", description="optional Vector3Stamped flapping input"
            ),
            DeclareLaunchArgument("cmd_topic", default_value="cmd", description="Float64MultiArray command output"),
            heli_node("synthesis_node"),
            heli_node("controller_node", remappings=remap),
            heli_node("reference_node"),
            recorder(remappings=remap),
        ]
    )
