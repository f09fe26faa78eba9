"""plant_sim_node's ``odom_rate`` on a real ROS 2 graph: odometry every sim_rate / odom_rate steps; a bad rate exits 2.

The plant owns simulated time (``publish_clock``), so its stamps are exact integers: /clock every 2 ms
(500 Hz), odometry and flapping on the 10 ms grid (100 Hz) only.  Best-effort topics may drop a message:
a gap is then a longer multiple of 10 ms, never a step of 2 ms.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import itertools
import unittest

import pytest
from ros_env import require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch_ros.actions import Node  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.bag.messages import stamp_ns  # noqa: E402

NS = 1_000_000_000
SIM_RATE, ODOM_RATE = 500.0, 100.0
STEP_NS, ODOM_NS = round(NS / SIM_RATE), round(NS / ODOM_RATE)


@pytest.mark.launch_test
def generate_test_description():
    plant = Node(
        package="heli_lmi_ros",
        executable="plant_sim_node",
        namespace=topics.DEFAULT_NAMESPACE,
        output="screen",
        parameters=[{"publish_clock": True, "sim_rate": SIM_RATE, "odom_rate": ODOM_RATE}],
    )
    # 250 Hz is 2 plant steps at 500 Hz but 2.5 control periods at 100 Hz: refused at start-up
    refused = Node(
        package="heli_lmi_ros",
        executable="plant_sim_node",
        namespace="refused",
        output="screen",
        parameters=[{"odom_rate": 250.0}],
    )
    return (
        LaunchDescription([plant, refused, launch_testing.actions.ReadyToTest()]),
        {"plant": plant, "refused": refused},
    )


class TestOdomRate(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("odom_rate_test")
        cls.odom = cls.g.collect(topics.ODOM, convert=lambda m: stamp_ns(m.header), depth=100)
        cls.flapping = cls.g.collect(topics.FLAPPING, convert=lambda m: stamp_ns(m.header), depth=100)
        cls.clock = cls.g.collect(topics.CLOCK, convert=lambda m: m.clock.sec * NS + m.clock.nanosec, depth=100)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def test_odometry_and_flapping_come_on_the_odom_rate_grid_while_the_clock_steps_at_sim_rate(self):
        self.assertTrue(self.g.spin_until(lambda: min(len(self.odom), len(self.flapping)) > 50, 60.0), "no odometry")
        for name, stamps in (("odom", self.odom), ("flapping", self.flapping)):
            off_grid = [t for t in stamps if t % ODOM_NS]
            self.assertEqual(off_grid, [], f"{name} stamps off the {ODOM_NS} ns grid")
            gaps = {b - a for a, b in itertools.pairwise(stamps)}
            self.assertEqual(min(gaps), ODOM_NS, f"{name}: consecutive stamps {sorted(gaps)} ns apart")
        clock_gaps = {b - a for a, b in itertools.pairwise(self.clock)}
        self.assertEqual(min(clock_gaps), STEP_NS, "the plant does not step at sim_rate")

    def test_a_rate_that_does_not_divide_is_refused_naming_the_fields(self, proc_info, proc_output, refused):
        proc_info.assertWaitForShutdown(process=refused, timeout=30)
        proc_output.assertWaitFor(
            "'odom_rate' (250.0 Hz) must be an integer multiple of 'control_rate' (100.0 Hz)",
            process=refused,
            timeout=5,
            stream="stderr",
        )


@launch_testing.post_shutdown_test()
class TestExitCodes(unittest.TestCase):
    def test_codes(self, proc_info, plant, refused):
        launch_testing.asserts.assertExitCodes(proc_info, process=plant)
        launch_testing.asserts.assertExitCodes(proc_info, allowable_exit_codes=[2], process=refused)
