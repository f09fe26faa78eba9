"""The paper's closed loop in one vehicle namespace: synthesis, controller, plant-sim, reference, recorder."""

from launch import LaunchDescription
from launch.substitutions import LaunchConfiguration

from heli_lmi_ros.nodes.launching import common_arguments, heli_node, recorder


def generate_launch_description() -> LaunchDescription:
    """Describe the closed loop: synthesis, controller, plant-sim (owner of /clock), reference, recorder."""
    return LaunchDescription(
        [
            *common_arguments(record_default="true"),
            heli_node("synthesis_node"),
            heli_node("controller_node"),
            # The plant owns simulated time (use_sim_time: it publishes /clock), so it runs on the wall clock.
            heli_node("plant_sim_node", {"publish_clock": LaunchConfiguration("use_sim_time")}, sim_time=False),
            heli_node("reference_node"),
            recorder(),
        ]
    )
