"""replay.launch.py: ``ros2 bag play`` of a bag's inputs drives a fresh controller_node; the new bag replays.

The input bag is an embedded run (6 s); the launch records the new commands, then the offline
replay recomputes every one of them from the new bag.  The live controller and the recorder see
the played states at different moments (executor delays; the controller's depth-5 best-effort
state queue drops samples the recorder keeps), so the two differ by far more than one period's
command change (0.0025 here); figures below.
The bound below separates the two: on the EventsExecutor, timing gave at most 0.45 over seven runs (figures
below and 0.19 in a colcon run), while the same bag replayed by a controller at a wrong rate (twice the control rate)
differs by about 1 (0.92-1.15 measured offline; the test replays it too, as a negative control).
Both run with ``state_timeout`` and ``flapping_timeout`` of ``TIMEOUT`` s instead of 0.1 s: the
node measures staleness at its own arrival times, the replay at the recorder's, and under load
the gaps between played states reached 0.119 s, so a 0.1 s timeout sends the failsafe in one and
not the other (a difference of timing, not of the control law this test compares).  The node
runs on rclpy's EventsExecutor, which takes its events in arrival order, as the recorder lays them
down: after a stall the single-threaded executor runs the overdue timer before the states queued
meanwhile, so its command uses a state the replay sees as superseded.  Measured at load 1.3-3
(2 cores), max_abs_diff over three runs each: single-threaded 1.34, 0.21, 0.14; events 0.19,
0.08, 0.45, 0.11, 0.08, 0.09.  The remaining excess is in the step transient (t 1-2.5 s): a
command the recorder receives late is replayed with the states that came meanwhile.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import importlib.util
import tempfile
import unittest
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_env import has_events_executor, require_ros

require_ros()
if importlib.util.find_spec("ros2bag") is None:
    pytest.skip("rosbag2's ros2 bag verb (ros2bag) is not installed", allow_module_level=True)
#: The comparison needs the EventsExecutor's arrival order (docstring).  Not a module-level skip: launch_testing's
#: plugin imports every test module while it collects, so such a skip would skip every launch test in the folder.
NO_EVENTS = "the live-vs-replay comparison needs rclpy's EventsExecutor (rclpy >= 7.1.4; this one has none)"

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.bag.recording import read_bag  # noqa: E402
from heli_lmi_ros.bag.replay import replay  # noqa: E402
from heli_lmi_ros.model.actuators import from_params as actuator_from_params  # noqa: E402
from heli_lmi_ros.model.hover import INPUT_NAMES, load_model  # noqa: E402
from heli_lmi_ros.settings import validate  # noqa: E402
from heli_lmi_ros.sim.embedded import run_closed_loop  # noqa: E402

TMP = Path(tempfile.mkdtemp())
SOURCE, REPLAYED = TMP / "source", TMP / "replayed"
TOLERANCE = 0.6
TIMEOUT = 0.5  # s, over four times the largest gap between played states seen under load
CONFIG = TMP / "heli_lmi.yaml"


@pytest.mark.launch_test
def generate_test_description():
    run_closed_loop(validate({"duration": 6.0}), SOURCE)
    share = get_package_share_directory("heli_lmi_ros")
    config = yaml.safe_load(Path(f"{share}/config/heli_lmi.yaml").read_text())
    executor = "events" if has_events_executor() else "single_threaded"
    config["/**"]["ros__parameters"].update(state_timeout=TIMEOUT, flapping_timeout=TIMEOUT, executor=executor)
    CONFIG.write_text(yaml.safe_dump(config))
    launch = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(f"{share}/launch/replay.launch.py"),
        # The test ends the launch itself once the bag has played (launch_testing needs its tests to end first).
        launch_arguments={
            "bag": str(SOURCE),
            "bag_path": str(REPLAYED),
            "config": str(CONFIG),
            "shutdown_when_played": "false",
        }.items(),
    )
    return LaunchDescription([launch, launch_testing.actions.ReadyToTest()])


class TestPlaying(unittest.TestCase):
    def test_the_bag_plays_to_its_end(self, proc_info):
        proc_info.assertWaitForShutdown(process="ros2", timeout=60)


@launch_testing.post_shutdown_test()
class TestReplayed(unittest.TestCase):
    def test_every_process_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    @unittest.skipUnless(has_events_executor(), NO_EVENTS)
    def test_the_new_commands_replay(self):
        played = read_bag(SOURCE, [topics.ODOM.name])[topics.ODOM.name]
        new = read_bag(REPLAYED, [topics.ODOM.name, topics.CMD.name, topics.GAINS.name])
        # Best-effort state on the loopback: all or nearly all played states were recorded.
        self.assertGreaterEqual(len(new[topics.ODOM.name]), 0.99 * len(played))
        self.assertLessEqual(len(new[topics.ODOM.name]), len(played))
        self.assertGreater(len(new[topics.CMD.name]), 300)  # 6 s at 100 Hz, minus start and end
        p = validate({})
        actuator = actuator_from_params(p, len(INPUT_NAMES))  # the loop's: its gains weigh the servo states
        failsafe = np.array(p["failsafe_command"])
        rep = replay(REPLAYED, load_model(), p["control_rate"], TIMEOUT, TIMEOUT, failsafe, actuator=actuator)
        self.assertEqual(rep.commands + rep.skipped, len(new[topics.CMD.name]))  # every new command compared
        self.assertGreater(rep.commands, 300)
        self.assertLessEqual(rep.max_abs_diff, TOLERANCE, rep)
        # Negative control: the comparison can fail.  The same bag replayed with servos of half the bandwidth
        # (the same replica states, other dynamics) differs by more than the tolerance.
        slow = replace(actuator, omega=0.5 * actuator.omega)
        wrong = replay(REPLAYED, load_model(), p["control_rate"], TIMEOUT, TIMEOUT, failsafe, actuator=slow)
        self.assertGreater(wrong.max_abs_diff, TOLERANCE, wrong)
