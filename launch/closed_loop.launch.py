"""The paper's closed loop in one vehicle namespace: synthesis, controller, plant-sim, reference, recorder.

Simulation defaults: ``engage_on_start:=true`` (engaged when the gains arrive) and
``scenario:=config`` (the config file's ``scenario``, the paper's steps by default).
``plant_model:=nonlinear`` flies the nonlinear helicopter (default: the config file's ``plant_model``).
"""

from launch import LaunchDescription
from launch.substitutions import LaunchConfiguration

from heli_lmi_ros.launching import (
    FROM_CONFIG,
    common_arguments,
    engagement_arguments,
    heli_node,
    plant_model_argument,
    plant_sim,
    recorder,
    reference,
)


def generate_launch_description() -> LaunchDescription:
    """Describe the closed loop: synthesis, controller, plant-sim (owner of /clock), reference, recorder."""
    return LaunchDescription(
        [
            *common_arguments(record_default="true"),
            *engagement_arguments(scenario=FROM_CONFIG, engage_on_start="true"),
            plant_model_argument(),
            heli_node("synthesis_node"),
            heli_node("controller_node"),
            # The plant owns simulated time (use_sim_time: it publishes /clock), so it runs on the wall clock.
            plant_sim({"publish_clock": LaunchConfiguration("use_sim_time")}),
            reference(),
            recorder(),
        ]
    )
