"""Replays a bag's inputs into a fresh controller_node and records its new commands.

``ros2 bag play`` publishes the bag's gains (latched), odom, flapping and reference of the
``namespace`` (default ``heli``); the recorder writes them with the new ``cmd`` to ``bag_path``;
the launch ends when the bag has played (``shutdown_when_played``).  Then
``heli-lmi replay <bag_path>`` recomputes every new command from the new bag.

The player starts once the controller (and the recorder) subscribe to every played topic, and
plays ``play_delay`` s after its own start (its publishers' discovery): a controller that starts
late under load would otherwise miss the first states and join mid-run, unlike the offline replay.
"""

import asyncio

from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    ExecuteProcess,
    OpaqueCoroutine,
    RegisterEventHandler,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import IncludeLaunchDescription, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.ros_adapters import get_ros_node

from heli_lmi_ros import topics
from heli_lmi_ros.launching import common_arguments, heli_node, recorder

INPUTS = (topics.GAINS, topics.ODOM, topics.FLAPPING, topics.REFERENCE)


async def _play(context: LaunchContext) -> None:
    ns = LaunchConfiguration("namespace").perform(context)
    names = [t.name_in(ns) for t in INPUTS]
    await _subscribed(context, names)
    bag, delay = LaunchConfiguration("bag"), LaunchConfiguration("play_delay")
    play = ExecuteProcess(cmd=["ros2", "bag", "play", bag, "--delay", delay, "--topics", *names], output="screen")
    end = EmitEvent(
        event=Shutdown(reason="bag played"), condition=IfCondition(LaunchConfiguration("shutdown_when_played"))
    )
    done = RegisterEventHandler(OnProcessExit(target_action=play, on_exit=[end]))
    await context.emit_event(IncludeLaunchDescription(LaunchDescription([done, play])))


async def _subscribed(context: LaunchContext, names: list[str]) -> None:
    """Wait until controller_node (and recorder_node when recording) subscribe to every topic of ``names``."""
    wanted = {"controller_node"}
    if IfCondition(LaunchConfiguration("record")).evaluate(context):
        wanted.add("recorder_node")
    node = get_ros_node(context)
    node.get_logger().info(f"waiting for {sorted(wanted)} to subscribe to {names}")
    while any(wanted - {i.node_name for i in node.get_subscriptions_info_by_topic(n)} for n in names):
        await asyncio.sleep(0.1)


def generate_launch_description() -> LaunchDescription:
    """Describe the replay: the bag's inputs played into a new controller_node, recorded with its new commands."""
    return LaunchDescription(
        [
            *common_arguments(record_default="true"),
            DeclareLaunchArgument("bag", description="rosbag2 MCAP bag directory to play"),
            DeclareLaunchArgument(
                "play_delay", default_value="1.0", description="s from the player's start to playing (discovery)"
            ),
            DeclareLaunchArgument(
                "shutdown_when_played", default_value="true", description="end the launch when the bag has played"
            ),
            heli_node("controller_node"),
            recorder(),
            OpaqueCoroutine(coroutine=_play),
        ]
    )
