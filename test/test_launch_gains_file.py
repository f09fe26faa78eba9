"""synthesis_node with ``gains_file``: a good file's gains are published unchanged, a refused one exits 1.

/heli loads a file written by this test (the default tracking design) and latches exactly its K, L
with an OK diagnostic; /heli2 gets the same file with one number edited: an ERROR diagnostic naming
the file, no gains, exit status 1 (as a failed synthesis at start-up).
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import tempfile
import unittest
from pathlib import Path

import pytest
import yaml
from ros_env import require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
import launch_testing.util  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch_ros.actions import Node  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.design import build_design, run_synthesis  # noqa: E402
from heli_lmi_ros.diagnostics import SYNTHESIS  # noqa: E402
from heli_lmi_ros.gains_file import dump_yaml, write_gains_file  # noqa: E402
from heli_lmi_ros.messages import gains_from_msg  # noqa: E402
from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES  # noqa: E402
from heli_lmi_ros.settings import validate  # noqa: E402

FILES: dict[str, Path] = {}
GAINS: dict[str, object] = {}


def _files() -> None:
    tmp = Path(tempfile.mkdtemp())
    params = validate({})
    design = build_design(params)
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    FILES["good"] = write_gains_file(tmp / "good.yaml", design, gains, certs, params)
    doc = yaml.safe_load(FILES["good"].read_text())
    doc["K"]["lon"][0] += 1e-9  # edited by hand under the old digest
    FILES["edited"] = tmp / "edited.yaml"
    FILES["edited"].write_text(dump_yaml(doc))
    GAINS["K"], GAINS["L"] = gains.K, gains.L


@pytest.mark.launch_test
def generate_test_description():
    _files()
    good = Node(
        package="heli_lmi_ros",
        executable="synthesis_node",
        namespace="heli",
        output="screen",
        parameters=[{"gains_file": str(FILES["good"])}],
    )
    edited = Node(
        package="heli_lmi_ros",
        executable="synthesis_node",
        namespace="heli2",
        output="screen",
        parameters=[{"gains_file": str(FILES["edited"])}],
    )
    return (
        LaunchDescription([good, edited, launch_testing.util.KeepAliveProc(), launch_testing.actions.ReadyToTest()]),
        {"good": good, "edited": edited},
    )


class TestGainsFile(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("gains_file_test")
        cls.gains = {ns: cls.g.collect(topics.GAINS, topics.GAINS.name_in(ns)) for ns in ("heli", "heli2")}
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def _status(self, ns: str) -> list:
        name = f"{SYNTHESIS} (/{ns})"
        return [s for d in self.diags for s in d.status if s.name == name]

    def test_1_the_good_file_is_published_bit_for_bit(self):
        self.assertTrue(self.g.spin_until(lambda: self.gains["heli"] and self._status("heli"), 60.0))
        K, L, tracked = gains_from_msg(self.gains["heli"][-1], INPUT_NAMES, STATE_NAMES)
        self.assertEqual(K.tobytes(), GAINS["K"].tobytes())
        self.assertEqual(L.tobytes(), GAINS["L"].tobytes())
        self.assertEqual(tracked, ["u", "v", "w", "psi"])
        self.assertEqual(self._status("heli")[-1].level, DiagnosticStatus.OK)

    def test_2_the_edited_file_is_refused(self, proc_info, proc_output, edited):
        proc_info.assertWaitForShutdown(process=edited, timeout=60)
        proc_output.assertWaitFor("gains file refused", process=edited, timeout=5, stream="stderr")
        self.g.spin_until(lambda: bool(self._status("heli2")), 5.0)
        status = self._status("heli2")
        self.assertTrue(status and status[-1].level == DiagnosticStatus.ERROR, status)
        self.assertIn("'gains_sha256' does not match", status[-1].message)
        self.assertIn(str(FILES["edited"]), status[-1].message)
        self.assertEqual(self.gains["heli2"], [])


@launch_testing.post_shutdown_test()
class TestExitCodes(unittest.TestCase):
    def test_codes(self, proc_info, good, edited):
        launch_testing.asserts.assertExitCodes(proc_info, process=good)
        launch_testing.asserts.assertExitCodes(proc_info, allowable_exit_codes=[1], process=edited)
