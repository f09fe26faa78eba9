"""Start-up refusals on a real ROS 2 graph: infeasible synthesis exits 1, a bad parameter exits 2.

Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import tempfile
import unittest
from pathlib import Path

import pytest
from models import write_no_controls
from ros_env import require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
import launch_testing.util  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch_ros.actions import Node  # noqa: E402


def _unstabilisable_model() -> str:
    return str(write_no_controls(Path(tempfile.mkdtemp())))


@pytest.mark.launch_test
def generate_test_description():
    synthesis = Node(
        package="heli_lmi_ros",
        executable="synthesis_node",
        output="screen",
        parameters=[{"model_file": _unstabilisable_model()}],
    )
    controller = Node(
        package="heli_lmi_ros", executable="controller_node", output="screen", parameters=[{"state_timeout": -1.0}]
    )
    return (
        # KeepAliveProc: both nodes exit on their own; the launch must outlive them for the active tests.
        LaunchDescription(
            [synthesis, controller, launch_testing.util.KeepAliveProc(), launch_testing.actions.ReadyToTest()]
        ),
        {"synthesis": synthesis, "controller": controller},
    )


class TestRefusals(unittest.TestCase):
    def test_both_exit(self, proc_info, proc_output, synthesis, controller):
        proc_info.assertWaitForShutdown(process=synthesis, timeout=60)
        proc_info.assertWaitForShutdown(process=controller, timeout=30)
        proc_output.assertWaitFor("not stabilisable", process=synthesis, timeout=5, stream="stderr")
        proc_output.assertWaitFor("state_timeout", process=controller, timeout=5)


@launch_testing.post_shutdown_test()
class TestExitCodes(unittest.TestCase):
    def test_codes(self, proc_info, synthesis, controller):
        launch_testing.asserts.assertExitCodes(proc_info, allowable_exit_codes=[1], process=synthesis)
        launch_testing.asserts.assertExitCodes(proc_info, allowable_exit_codes=[2], process=controller)
