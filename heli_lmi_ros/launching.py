"""Pieces the launch files share: the common launch arguments and a heli_lmi_ros node in the vehicle namespace."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from launch import LaunchContext
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from heli_lmi_ros.topics import DEFAULT_NAMESPACE

#: Value of the ``scenario`` / ``engage_on_start`` launch arguments that leaves the config file's value.
FROM_CONFIG = "config"


def common_arguments(record_default: str) -> list[DeclareLaunchArgument]:
    """``config``, ``namespace``, ``use_sim_time``, ``record``, ``bag_path``."""
    return [
        DeclareLaunchArgument(
            "config",
            default_value=PathJoinSubstitution([FindPackageShare("heli_lmi_ros"), "config", "heli_lmi.yaml"]),
            description="ros__parameters file for every node",
        ),
        DeclareLaunchArgument(
            "namespace",
            default_value=DEFAULT_NAMESPACE,
            description="vehicle namespace of every node and topic (relative: under a PushRosNamespace)",
        ),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="run the nodes on /clock"),
        DeclareLaunchArgument("record", default_value=record_default, description="record the vehicle's topics"),
        DeclareLaunchArgument("bag_path", default_value="", description="bag directory (empty: heli_lmi_bag_<time>)"),
    ]


def heli_node(
    executable: str,
    extra: dict[str, Any] | None = None,
    sim_time: bool = True,
    remappings: Sequence[tuple[Any, Any]] = (),
    **kwargs: Any,
) -> Node:
    """Describe a node of this package in the ``namespace`` argument with the ``config`` file (+ ``extra``).

    ``sim_time``: pass the ``use_sim_time`` argument (the plant, which owns simulated time, does not).
    """
    params: list[Any] = [LaunchConfiguration("config")]
    if sim_time:
        params.append({"use_sim_time": LaunchConfiguration("use_sim_time")})
    if extra:
        params.append(extra)
    return Node(
        package="heli_lmi_ros",
        executable=executable,
        name=executable,
        namespace=LaunchConfiguration("namespace"),
        parameters=params,
        remappings=list(remappings),
        output="screen",
        **kwargs,
    )


def recorder(remappings: Sequence[tuple[Any, Any]] = ()) -> Node:
    """recorder_node when ``record`` is true, writing to ``bag_path``."""
    return heli_node(
        "recorder_node",
        {"bag_path": LaunchConfiguration("bag_path")},
        remappings=remappings,
        condition=IfCondition(LaunchConfiguration("record")),
    )


def engagement_arguments(scenario: str, engage_on_start: str) -> list[DeclareLaunchArgument]:
    """Declare reference_node's ``scenario`` and ``engage_on_start`` with these defaults (``config``: the file's)."""
    return [
        DeclareLaunchArgument(
            "scenario",
            default_value=scenario,
            description="steps run once engaged: 'paper', a scenario YAML path, '' (none: hover, setpoints) "
            f"or '{FROM_CONFIG}' (the config file's 'scenario'); heading targets relative to the engagement heading",
        ),
        DeclareLaunchArgument(
            "engage_on_start",
            default_value=engage_on_start,
            description="true: engage when the gains and odometry are in; false: hold until "
            f"<namespace>/reference_node/engage is called; '{FROM_CONFIG}': the config file's value",
        ),
    ]


def reference(remappings: Sequence[tuple[Any, Any]] = ()) -> OpaqueFunction:
    """Describe reference_node with the ``scenario`` and ``engage_on_start`` arguments over the config file."""

    def describe(context: LaunchContext) -> list[Node]:
        extra: dict[str, Any] = {}
        scenario = LaunchConfiguration("scenario").perform(context)
        if scenario != FROM_CONFIG:
            extra["scenario"] = ParameterValue(scenario, value_type=str)  # never YAML-typed ('' stays a string)
        engage = LaunchConfiguration("engage_on_start").perform(context).strip().lower()
        if engage != FROM_CONFIG:
            if engage not in ("true", "false"):
                raise ValueError(
                    f"launch argument 'engage_on_start' must be true, false or {FROM_CONFIG}, got {engage!r}"
                )
            extra["engage_on_start"] = engage == "true"
        return [heli_node("reference_node", extra, remappings=remappings)]

    return OpaqueFunction(function=describe)


def plant_model_argument() -> DeclareLaunchArgument:
    """Declare ``plant_model``: plant_sim_node's airframe (``config``: the config file's)."""
    return DeclareLaunchArgument(
        "plant_model",
        default_value=FROM_CONFIG,
        description=f"plant_sim_node's airframe: 'linear', 'nonlinear' or '{FROM_CONFIG}' (the config file's)",
    )


def plant_sim(extra: dict[str, Any]) -> OpaqueFunction:
    """Describe plant_sim_node on the wall clock (it may own /clock) with ``extra`` and the ``plant_model`` argument."""

    def describe(context: LaunchContext) -> list[Node]:
        params = dict(extra)
        plant_model = LaunchConfiguration("plant_model").perform(context)
        if plant_model != FROM_CONFIG:
            params["plant_model"] = plant_model  # the node's own check refuses another value, naming the field
        return [heli_node("plant_sim_node", params, sim_time=False)]

    return OpaqueFunction(function=describe)
