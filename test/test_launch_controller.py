"""controller.launch.py for a vehicle with its own estimator: state and command topics remapped, REP-103 odometry.

The "vehicle" is plant_sim_node outside the heli namespace, publishing ENU/FLU odometry on
/ext/odom and taking commands on /ext/cmd; the launch file's remapping arguments connect it.
The recorder records the remapped topics under their real names.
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
from launch import LaunchDescription  # noqa: E402
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
from launch_ros.actions import Node  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.messages import odometry_to_state  # noqa: E402
from heli_lmi_ros.recording import read_bag  # noqa: E402
from heli_lmi_ros.reference import paper_scenario  # noqa: E402

SHARE = get_package_share_directory("heli_lmi_ros")
BAG = Path(tempfile.mkdtemp()) / "controller_bag"
EXT = {"odom": "/ext/odom", "flapping": "/ext/flapping", "cmd": "/ext/cmd"}


@pytest.mark.launch_test
def generate_test_description():
    controller = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(f"{SHARE}/launch/controller.launch.py"),
        launch_arguments={
            "odom_topic": EXT["odom"],
            "flapping_topic": EXT["flapping"],
            "cmd_topic": EXT["cmd"],
            "record": "true",
            "bag_path": str(BAG),
        }.items(),
    )
    vehicle = Node(
        package="heli_lmi_ros",
        executable="plant_sim_node",
        namespace="vehicle",
        parameters=[{"odom_frame_convention": "enu"}],
        remappings=list(EXT.items()),
        output="screen",
    )
    return LaunchDescription([controller, vehicle, launch_testing.actions.ReadyToTest()])


class TestController(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("controller_launch_test")
        cls.odom = cls.g.collect(topics.ODOM, EXT["odom"])
        cls.cmds = cls.g.collect(topics.CMD, EXT["cmd"])
        cls.default_cmds = cls.g.collect(topics.CMD)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def test_the_vehicle_tracks_the_step_through_the_remapped_topics(self):
        self.assertTrue(self.g.spin_until(lambda: self.cmds, 90.0), f"no command on {EXT['cmd']}")
        self.assertEqual(self.odom[-1].header.frame_id, "odom")  # the vehicle speaks REP-103
        target = paper_scenario().targets[0]

        def tracked():
            return self.odom and abs(odometry_to_state(self.odom[-1])[0][0] - target[0]) < 0.02 * target[0]

        self.assertTrue(self.g.spin_until(tracked, 60.0), f"u = {odometry_to_state(self.odom[-1])[0][0]}")
        self.assertEqual(self.default_cmds, [], "commands also went to the unmapped topic")


@launch_testing.post_shutdown_test()
class TestBag(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_the_recorder_recorded_the_remapped_topics(self):
        data = read_bag(BAG)
        self.assertLessEqual({EXT["odom"], EXT["cmd"], topics.GAINS.name, topics.REFERENCE.name}, set(data))
        self.assertNotIn(topics.ODOM.name, data)
        self.assertGreater(len(data[EXT["cmd"]]), 100)
