"""The paper's closed loop over topics: synthesis, controller, plant-sim, reference, recorder."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    config = LaunchConfiguration("config")
    use_sim_time = LaunchConfiguration("use_sim_time")
    args = [
        DeclareLaunchArgument(
            "config",
            default_value=PathJoinSubstitution([FindPackageShare("heli_lmi_ros"), "config", "heli_lmi.yaml"]),
            description="ros__parameters file for every node",
        ),
        DeclareLaunchArgument("record", default_value="true", description="record all topics to MCAP"),
        DeclareLaunchArgument("bag_path", default_value="", description="bag directory (empty: heli_lmi_bag_<time>)"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="plant_sim publishes /clock"),
    ]
    common = [config, {"use_sim_time": use_sim_time}]

    def node(executable: str, extra: dict | None = None, **kwargs: object) -> Node:
        return Node(
            package="heli_lmi_ros",
            executable=executable,
            name=executable,
            parameters=[*common, *([extra] if extra else [])],
            output="screen",
            **kwargs,
        )

    return LaunchDescription(
        [
            *args,
            node("synthesis_node"),
            node("controller_node"),
            # The plant owns simulated time, so it runs on the wall clock itself.
            Node(
                package="heli_lmi_ros",
                executable="plant_sim_node",
                name="plant_sim_node",
                parameters=[config, {"publish_clock": use_sim_time}],
                output="screen",
            ),
            node("reference_node"),
            node(
                "recorder_node",
                {"bag_path": LaunchConfiguration("bag_path")},
                condition=IfCondition(LaunchConfiguration("record")),
            ),
        ]
    )
