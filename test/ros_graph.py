"""A test-side rclpy node for the launch tests: subscribe, spin until, call services, set parameters.

Import only after :func:`ros_env.require_ros`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import SetBool, Trigger

from heli_lmi_ros.nodes.common import FACTORY, qos
from heli_lmi_ros.topics import TopicSpec


class Graph:
    """One rclpy node that collects messages and talks to the launched nodes."""

    def __init__(self, name: str) -> None:
        rclpy.init()
        self.node = rclpy.create_node(name)
        # One executor holding the node: rclpy.spin_once(node) adds and removes the node on every call, and
        # each add wakes the wait at once to rebuild it, which doubles the cost of a callback and starves a
        # test that takes hundreds of messages a second.
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown()

    def spin_once(self, timeout: float) -> None:
        """Run one ready callback, waiting at most ``timeout`` s for one."""
        self.executor.spin_once(timeout_sec=timeout)

    def collect(
        self,
        spec: TopicSpec,
        name: str | None = None,
        convert: Callable[[Any], Any] = lambda m: m,
        depth: int | None = None,
    ) -> list:
        """Append every message of ``spec`` (on ``name``, default its default-namespace name) to a list.

        ``depth`` overrides the topic's history depth: a test that counts messages needs one deep enough
        for what arrives while it is not spinning (the table's 10 is 0.1 s of commands).
        """
        out: list = []
        self.node.create_subscription(
            FACTORY.cls(spec.msgtype), name or spec.name, lambda m: out.append(convert(m)), qos(spec, depth)
        )
        return out

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.spin_once(0.05)
            if predicate():
                return True
        return False

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f"{name} not available")
            future = client.call_async(request)
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)
            if future.result() is None:
                raise AssertionError(f"{name} did not answer")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def pause(self, plant: str, paused: bool) -> None:
        """``<plant>/set_paused`` (plant: the node's fully qualified name)."""
        if not self.call(SetBool, f"{plant}/set_paused", SetBool.Request(data=paused)).success:
            raise AssertionError(f"{plant}/set_paused refused")

    def trigger(self, name: str) -> Any:
        """Call the std_srvs/Trigger service ``name``; returns its response (success, message)."""
        return self.call(Trigger, name, Trigger.Request())

    def set_double_array(self, node: str, name: str, values: list[float]) -> Any:
        """``ros2 param set`` of a double array; returns the SetParametersResult."""
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=values)
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        return self.call(SetParameters, f"{node}/set_parameters", req).results[0]

    def set_double(self, node: str, name: str, value: float) -> Any:
        req = SetParameters.Request(
            parameters=[
                Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
            ]
        )
        return self.call(SetParameters, f"{node}/set_parameters", req).results[0]
