"""The launched closed loop on a real ROS 2 graph: commands, tracking, refused parameters, failsafe.

Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import time
import unittest

import pytest
from ros_env import require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
import rclpy  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
from launch_testing_ros import WaitForTopics  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.nodes.common import qos  # noqa: E402
from heli_lmi_ros.reference import paper_scenario  # noqa: E402


@pytest.mark.launch_test
def generate_test_description():
    launch_file = f"{get_package_share_directory('heli_lmi_ros')}/launch/closed_loop.launch.py"
    loop = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(launch_file), launch_arguments={"record": "false"}.items()
    )
    return LaunchDescription([loop, launch_testing.actions.ReadyToTest()])


class TestClosedLoop(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rclpy.init()
        cls.node = rclpy.create_node("closed_loop_test")
        cls.cmds, cls.odom, cls.diags = [], [], []
        cls.node.create_subscription(
            Float64MultiArray, topics.CMD.name, lambda m: cls.cmds.append(list(m.data)), qos(topics.CMD)
        )
        cls.node.create_subscription(Odometry, topics.ODOM.name, cls.odom.append, qos(topics.ODOM))
        cls.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS.name, cls.diags.append, qos(topics.DIAGNOSTICS)
        )

    @classmethod
    def tearDownClass(cls):
        cls.node.destroy_node()
        rclpy.shutdown()

    def spin_until(self, predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.05)
            if predicate():
                return True
        return False

    def call(self, srv_type, name, request, timeout=10.0):
        client = self.node.create_client(srv_type, name)
        self.assertTrue(client.wait_for_service(timeout_sec=timeout), f"{name} not available")
        future = client.call_async(request)
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout)
        self.node.destroy_client(client)
        self.assertIsNotNone(future.result(), f"{name} did not answer")
        return future.result()

    def test_1_commands_flow_and_the_step_is_tracked(self):
        with WaitForTopics([(topics.CMD.name, Float64MultiArray)], timeout=90.0):
            pass
        target = paper_scenario().targets[0]
        # u reaches the 5 m/s step within 2 % (step 1 s after the gains, about 6 s to settle).
        tracked = self.spin_until(
            lambda: self.odom and abs(self.odom[-1].twist.twist.linear.x - target[0]) < 0.02 * target[0], 60.0
        )
        self.assertTrue(tracked, f"u = {self.odom[-1].twist.twist.linear.x if self.odom else None}, target {target[0]}")
        self.assertGreater(len(self.cmds), 100)
        self.assertTrue(all(abs(v) <= 1.0 for c in self.cmds for v in c))

    def test_2_a_bad_parameter_is_refused_with_its_reason(self):
        def param(name, **value):
            return Parameter(name=name, value=ParameterValue(**value))

        req = SetParameters.Request(
            parameters=[param("state_timeout", type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0)]
        )
        res = self.call(SetParameters, "/controller_node/set_parameters", req).results[0]
        self.assertFalse(res.successful)
        self.assertIn("state_timeout", res.reason)
        # Arrays are not range-checked by rclpy: the node's own check refuses them, naming the field.
        req = SetParameters.Request(
            parameters=[
                param(
                    "failsafe_command",
                    type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                    double_array_value=[0.0, 0.0, 2.0, 0.0],
                )
            ]
        )
        res = self.call(SetParameters, "/controller_node/set_parameters", req).results[0]
        self.assertFalse(res.successful)
        self.assertIn("'failsafe_command' must be a list of numbers in [-1.0, 1.0]", res.reason)

    def test_3_stale_state_gives_the_failsafe_and_an_error(self):
        self.assertTrue(self.call(SetBool, "/plant_sim_node/set_paused", SetBool.Request(data=True)).success)
        self.diags.clear()

        def stale_error():
            return any(
                s.name.endswith("controller") and s.level == DiagnosticStatus.ERROR and "stale_state" in s.message
                for d in self.diags
                for s in d.status
            )

        self.assertTrue(self.spin_until(stale_error, 10.0), "no ERROR diagnostic for stale state")
        self.cmds.clear()
        self.assertTrue(self.spin_until(lambda: len(self.cmds) > 5, 5.0))
        self.assertEqual(self.cmds[-1], [0.0, 0.0, 0.0, 0.0])  # config/heli_lmi.yaml failsafe_command
        self.call(SetBool, "/plant_sim_node/set_paused", SetBool.Request(data=False))


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
