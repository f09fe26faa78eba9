"""The launched closed loop on a real ROS 2 graph: commands, tracking, run-time parameters, failsafe.

Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import unittest

import pytest
from ros_env import require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.core.reference import paper_scenario  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import CONTROLLER  # noqa: E402

NS = f"/{topics.DEFAULT_NAMESPACE}"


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
        cls.g = Graph("closed_loop_test")
        cls.cmds = cls.g.collect(topics.CMD, convert=lambda m: list(m.data))
        cls.odom = cls.g.collect(topics.ODOM)
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def test_1_commands_flow_and_the_step_is_tracked(self):
        self.assertTrue(self.g.spin_until(lambda: self.cmds, 90.0), "no command within 90 s")
        target = paper_scenario().targets[0]
        # u reaches the 5 m/s step within 2 % (step 1 s after the gains, about 6 s to settle).
        tracked = self.g.spin_until(
            lambda: self.odom and abs(self.odom[-1].twist.twist.linear.x - target[0]) < 0.02 * target[0], 60.0
        )
        self.assertTrue(tracked, f"u = {self.odom[-1].twist.twist.linear.x if self.odom else None}, target {target[0]}")
        self.assertGreater(len(self.cmds), 100)
        self.assertTrue(all(abs(v) <= 1.0 for c in self.cmds for v in c))
        # The status names carry the vehicle's namespace.
        self.assertIn(f"{CONTROLLER} ({NS})", {s.name for d in self.diags for s in d.status})

    def test_2_parameters_are_set_or_refused_with_their_reason(self):
        node = f"{NS}/controller_node"
        res = self.g.set_double(node, "state_timeout", -1.0)
        self.assertFalse(res.successful)
        self.assertIn("state_timeout", res.reason)
        # Arrays arrive as array.array and are not range-checked by rclpy: the node's own check takes
        # a valid one and refuses an invalid one, naming the field.
        self.assertTrue(self.g.set_double_array(node, "failsafe_command", [0.1, 0.0, 0.0, 0.0]).successful)
        res = self.g.set_double_array(node, "failsafe_command", [0.0, 0.0, 2.0, 0.0])
        self.assertFalse(res.successful)
        self.assertIn("'failsafe_command' must be a list of numbers in [-1.0, 1.0]", res.reason)

    def test_3_stale_state_gives_the_failsafe_and_an_error(self):
        self.g.pause(f"{NS}/plant_sim_node", True)
        self.diags.clear()

        def stale_error():
            return any(
                s.name.startswith(CONTROLLER) and s.level == DiagnosticStatus.ERROR and "stale_state" in s.message
                for d in self.diags
                for s in d.status
            )

        self.assertTrue(self.g.spin_until(stale_error, 10.0), "no ERROR diagnostic for stale state")
        self.cmds.clear()
        self.assertTrue(self.g.spin_until(lambda: len(self.cmds) > 5, 5.0))
        self.assertEqual(self.cmds[-1], [0.1, 0.0, 0.0, 0.0])  # the failsafe_command set in test_2
        self.g.pause(f"{NS}/plant_sim_node", False)


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
