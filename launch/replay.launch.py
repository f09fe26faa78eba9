"""Replays a bag's inputs into a fresh controller_node and records its new commands.

``ros2 bag play`` publishes the bag's gains (latched), odom, flapping and reference of the
``namespace`` (default ``heli``) after ``play_delay`` s; the recorder writes them with the new
``cmd`` to ``bag_path``; the launch ends when the bag has played (``shutdown_when_played``).  Then
``heli-lmi replay <bag_path>`` recomputes every new command from the new bag.
"""

from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    ExecuteProcess,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration

from heli_lmi_ros import topics
from heli_lmi_ros.nodes.launching import common_arguments, heli_node, recorder

INPUTS = (topics.GAINS, topics.ODOM, topics.FLAPPING, topics.REFERENCE)


def _play(context: LaunchContext) -> list:
    ns = LaunchConfiguration("namespace").perform(context)
    play = ExecuteProcess(
        cmd=["ros2", "bag", "play", LaunchConfiguration("bag"), "--topics", *(t.name_in(ns) for t in INPUTS)],
        output="screen",
    )
    end = EmitEvent(
        event=Shutdown(reason="bag played"), condition=IfCondition(LaunchConfiguration("shutdown_when_played"))
    )
    done = RegisterEventHandler(OnProcessExit(target_action=play, on_exit=[end]))
    return [done, TimerAction(period=LaunchConfiguration("play_delay"), actions=[play])]


def generate_launch_description() -> LaunchDescription:
    """Describe the replay: the bag's inputs played into a new controller_node, recorded with its new commands."""
    return LaunchDescription(
        [
            *common_arguments(record_default="true"),
            DeclareLaunchArgument("bag", description="rosbag2 MCAP bag directory to play"),
            DeclareLaunchArgument("play_delay", default_value="3.0", description="s before playing (discovery)"),
            DeclareLaunchArgument(
                "shutdown_when_played", default_value="true", description="end the launch when the bag has played"
            ),
            heli_node("controller_node"),
            recorder(),
            OpaqueFunction(function=_play),
        ]
    )
