"""A real vehicle's controller: synthesis, controller, reference (+ recorder), no plant.

The vehicle's own estimator publishes the state and its actuator interface takes the commands:
``odom_topic``, ``flapping_topic`` and ``cmd_topic`` remap them (defaults: the namespace's
``odom``, ``flapping``, ``cmd``).  The odometry may be NED/FRD or REP-103 ENU/FLU (README "Frames").

It starts by HOLDING: once the gains and a valid odometry are in, the references are zero body
velocities and the heading measured then.  Nothing else runs until
``ros2 service call /<namespace>/reference_node/engage std_srvs/srv/Trigger``; ``.../hold`` goes
back to holding.  ``scenario`` (default '': none, hover at the engagement heading and take
setpoints) is the only way to run steps, with headings relative to the engagement heading; for
simulation and tests ``scenario:=paper engage_on_start:=true`` gives the paper's steps at once.
``cmd`` is an offset from the model's hover trim, +-1 = the model's full throw (README "Topics").
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from heli_lmi_ros.launching import common_arguments, engagement_arguments, heli_node, recorder, reference


def generate_launch_description() -> LaunchDescription:
    """Describe synthesis, controller, reference (holding) and recorder; odom, flapping and cmd remappable."""
    remap = [(name, LaunchConfiguration(f"{name}_topic")) for name in ("odom", "flapping", "cmd")]
    return LaunchDescription(
        [
            *common_arguments(record_default="false"),
            # A real vehicle: no steps unless asked for, and a hold until the engage service.
            *engagement_arguments(scenario="", engage_on_start="false"),
            DeclareLaunchArgument("odom_topic", default_value="odom", description="nav_msgs/Odometry state input"),
            DeclareLaunchArgument(
                "flapping_topic", default_value="flapping", description="optional Vector3Stamped flapping input"
            ),
            DeclareLaunchArgument("cmd_topic", default_value="cmd", description="Float64MultiArray command output"),
            heli_node("synthesis_node"),
            heli_node("controller_node", remappings=remap),
            reference(remappings=remap[:1]),  # the reference generator reads the heading from the same odometry
            recorder(remappings=remap),
        ]
    )
