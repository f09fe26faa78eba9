"""The launched loop under ``use_sim_time``: a paused plant stops /clock, yet the failsafe and the ERROR come.

The controller's staleness watchdog runs on the steady clock, so it fires although the node's
own (simulated) clock has stopped.  The recorder stamps what it records with the graph's clock:
the bag's receive times are simulated time, next to the plant's header stamps.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import tempfile
import unittest
from pathlib import Path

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
from heli_lmi_ros.bag.messages import stamp_ns  # noqa: E402
from heli_lmi_ros.bag.recording import read_bag  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import CONTROLLER  # noqa: E402

BAG = Path(tempfile.mkdtemp()) / "sim_time_bag"
PLANT = f"/{topics.DEFAULT_NAMESPACE}/plant_sim_node"


@pytest.mark.launch_test
def generate_test_description():
    launch_file = f"{get_package_share_directory('heli_lmi_ros')}/launch/closed_loop.launch.py"
    loop = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(launch_file),
        launch_arguments={"use_sim_time": "true", "record": "true", "bag_path": str(BAG)}.items(),
    )
    return LaunchDescription([loop, launch_testing.actions.ReadyToTest()])


class TestSimTime(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("sim_time_test")
        cls.cmds = cls.g.collect(topics.CMD, convert=lambda m: list(m.data))
        cls.clock = cls.g.collect(topics.CLOCK)
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def test_1_commands_flow(self):
        self.assertTrue(self.g.spin_until(lambda: len(self.cmds) > 200, 90.0), "no commands under sim time")

    def test_2_paused_plant_gives_the_failsafe_on_the_steady_clock(self):
        self.g.pause(PLANT, True)
        self.g.spin_until(lambda: False, 0.5)
        self.clock.clear()
        self.diags.clear()

        def stale_error():
            return any(
                s.name.startswith(CONTROLLER)
                and s.level == DiagnosticStatus.ERROR
                and "stale_state" in s.message
                and any(kv.key == "stale_on" for kv in s.values)
                for d in self.diags
                for s in d.status
            )

        self.assertTrue(self.g.spin_until(stale_error, 5.0), "no ERROR diagnostic while /clock is stopped")
        self.cmds.clear()
        self.assertTrue(self.g.spin_until(lambda: len(self.cmds) > 20, 3.0), "no failsafe commands")
        self.assertEqual(self.cmds[-1], [0.0, 0.0, 0.0, 0.0])  # config/heli_lmi.yaml failsafe_command
        self.assertEqual(self.clock, [], "/clock kept running: the check would not be about a stopped clock")
        self.g.pause(PLANT, False)
        self.assertTrue(self.g.spin_until(lambda: len(self.clock) > 10, 5.0))


@launch_testing.post_shutdown_test()
class TestBag(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_recorded_times_are_the_simulated_clock(self):
        odom = read_bag(BAG, [topics.ODOM.name])[topics.ODOM.name]
        self.assertGreater(len(odom), 500)
        # Receive time (the node clock when the recorder's callback ran) vs the plant's stamp (its
        # simulated time): apart by the recorder's processing lag (up to a few 100 ms seen on 2 busy
        # cores), while a wall-clock receive time would be decades away.
        lags = sorted(abs(t - stamp_ns(m.header)) for t, m in odom)
        self.assertLess(lags[-1], 1_000_000_000, f"largest |receive - stamp| {lags[-1]} ns")
        self.assertLess(lags[len(lags) // 2], 50_000_000, f"median |receive - stamp| {lags[len(lags) // 2]} ns")
