"""replay.launch.py: ``ros2 bag play`` of a bag's inputs drives a fresh controller_node; the new bag replays.

The input bag is an embedded run (6 s); the launch records the new commands, then the offline
replay recomputes every one of them from the new bag.  The live controller and the recorder see
the played states at different moments (executor delays; the controller's depth-5 best-effort
state queue drops samples the recorder keeps), so the two differ by far more than one period's
command change (0.0025 here): 0.015 on a quiet machine, 0.074 measured at load 12 on 2 cores.
The bound below is a tenth of the command range: it catches a replay that is not the same
controller (wrong gains or rate give differences of order 1), not executor timing.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import importlib.util
import tempfile
import unittest
from pathlib import Path

import numpy as np
import pytest
from ros_env import require_ros

require_ros()
if importlib.util.find_spec("ros2bag") is None:
    pytest.skip("rosbag2's ros2 bag verb (ros2bag) is not installed", allow_module_level=True)

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.embedded import run_closed_loop  # noqa: E402
from heli_lmi_ros.model import load_model  # noqa: E402
from heli_lmi_ros.recording import read_bag  # noqa: E402
from heli_lmi_ros.replay import replay  # noqa: E402
from heli_lmi_ros.settings import validate  # noqa: E402

TMP = Path(tempfile.mkdtemp())
SOURCE, REPLAYED = TMP / "source", TMP / "replayed"
TOLERANCE = 0.1


@pytest.mark.launch_test
def generate_test_description():
    run_closed_loop(validate({"duration": 6.0}), SOURCE)
    launch = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(f"{get_package_share_directory('heli_lmi_ros')}/launch/replay.launch.py"),
        # The test ends the launch itself once the bag has played (launch_testing needs its tests to end first).
        launch_arguments={"bag": str(SOURCE), "bag_path": str(REPLAYED), "shutdown_when_played": "false"}.items(),
    )
    return LaunchDescription([launch, launch_testing.actions.ReadyToTest()])


class TestPlaying(unittest.TestCase):
    def test_the_bag_plays_to_its_end(self, proc_info):
        proc_info.assertWaitForShutdown(process="ros2", timeout=60)


@launch_testing.post_shutdown_test()
class TestReplayed(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_the_new_commands_replay(self):
        played = read_bag(SOURCE, [topics.ODOM.name])[topics.ODOM.name]
        new = read_bag(REPLAYED, [topics.ODOM.name, topics.CMD.name, topics.GAINS.name])
        # Best-effort state on the loopback: all or nearly all played states were recorded.
        self.assertGreaterEqual(len(new[topics.ODOM.name]), 0.99 * len(played))
        self.assertLessEqual(len(new[topics.ODOM.name]), len(played))
        self.assertGreater(len(new[topics.CMD.name]), 300)  # 6 s at 100 Hz, minus start and end
        p = validate({})
        rep = replay(
            REPLAYED,
            load_model(),
            p["control_rate"],
            p["state_timeout"],
            p["flapping_timeout"],
            np.array(p["failsafe_command"]),
        )
        self.assertEqual(rep.commands + rep.skipped, len(new[topics.CMD.name]))  # every new command compared
        self.assertGreater(rep.commands, 300)
        self.assertLessEqual(rep.max_abs_diff, TOLERANCE, rep)
