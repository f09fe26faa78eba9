"""synthesis_node with ``gains_file``: a good file's gains are published unchanged, every bad one exits 1.

Four synthesis nodes load files written by this test (the default tracking design):

- /heli: the good file; it latches exactly its K, L with an OK diagnostic;
- /heli2: one number edited under the old digest (stale certificates);
- /heli3: L doubled and the digest recomputed by hand, so only the re-computed certificates refuse it;
- /heli4: the good file, on a node configured with another actuator model (actuator_delay 0.05 s).

Each refused one publishes an ERROR diagnostic naming the file and no gains, and exits with status 1
(as a failed synthesis at start-up).  Skipped, with the reason, where rclpy / launch_testing or the
colcon-installed package are missing.
"""

from __future__ import annotations

import tempfile
import unittest
from pathlib import Path

import numpy as np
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
from heli_lmi_ros.bag.messages import gains_from_msg  # noqa: E402
from heli_lmi_ros.gains_file import LAGS_KEY, dump_yaml, gains_digest, write_gains_file  # noqa: E402
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES  # noqa: E402
from heli_lmi_ros.pipeline import build_design, run_synthesis  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import SYNTHESIS  # noqa: E402
from heli_lmi_ros.settings import validate  # noqa: E402

FILES: dict[str, Path] = {}
GAINS: dict[str, np.ndarray] = {}
REPLICA: list[str] = []
#: namespace -> (file, extra parameters, what its ERROR diagnostic says); /heli is the good one
REFUSED = {
    "heli2": ("edited", {}, "'gains_sha256' does not match"),
    "heli3": ("forged", {}, "certificate(s) failed: step_set_within_authority"),
    "heli4": ("good", {"actuator_delay": 0.05}, "'actuators.sha256' is"),
}


def _files() -> None:
    tmp = Path(tempfile.mkdtemp())
    params = validate({})
    design = build_design(params)
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    FILES["good"] = write_gains_file(tmp / "good.yaml", design, gains, certs, params)
    GAINS["K"], GAINS["L"] = gains.K, gains.L
    # the sampled design's actuator columns, between the airframe's states and the integrals
    REPLICA.extend(design.system.state_names[len(STATE_NAMES) : design.system.n])

    doc = yaml.safe_load(FILES["good"].read_text())
    doc["K"]["lon"]["u"] += 1e-9  # edited by hand under the old digest
    FILES["edited"] = tmp / "edited.yaml"
    FILES["edited"].write_text(dump_yaml(doc))

    doc = yaml.safe_load(FILES["good"].read_text())
    doc["L"] = {r: {c: 2.0 * v for c, v in row.items()} for r, row in doc["L"].items()}
    L = 2.0 * gains.L
    doc["gains_sha256"] = gains_digest(
        doc["mode"], gains.K, L, None, doc["gamma"], doc["tau1"], doc["tau2"], doc["claims"], doc[LAGS_KEY]
    )
    FILES["forged"] = tmp / "forged.yaml"
    FILES["forged"].write_text(dump_yaml(doc))


def _node(ns: str, file: str, extra: dict) -> Node:
    return Node(
        package="heli_lmi_ros",
        executable="synthesis_node",
        namespace=ns,
        output="screen",
        parameters=[{"gains_file": str(FILES[file]), **extra}],
    )


@pytest.mark.launch_test
def generate_test_description():
    _files()
    nodes = {"heli": _node("heli", "good", {})}
    nodes.update({ns: _node(ns, file, extra) for ns, (file, extra, _) in REFUSED.items()})
    return (
        # KeepAliveProc: the refused nodes exit on their own; the launch must outlive them for the tests.
        LaunchDescription([*nodes.values(), launch_testing.util.KeepAliveProc(), launch_testing.actions.ReadyToTest()]),
        {"nodes": nodes},
    )


class TestGainsFile(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("gains_file_test")
        cls.gains = {ns: cls.g.collect(topics.GAINS, topics.GAINS.name_in(ns)) for ns in ("heli", *REFUSED)}
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def _status(self, ns: str) -> list:
        name = f"{SYNTHESIS} (/{ns})"
        return [s for d in self.diags for s in d.status if s.name == name]

    def test_1_the_good_file_is_published_bit_for_bit(self):
        self.assertTrue(self.g.spin_until(lambda: self.gains["heli"] and self._status("heli"), 60.0))
        K, L, tracked, lags = gains_from_msg(self.gains["heli"][-1], INPUT_NAMES, STATE_NAMES, REPLICA)
        self.assertEqual(K.tobytes(), GAINS["K"].tobytes())
        self.assertEqual(L.tobytes(), GAINS["L"].tobytes())
        self.assertEqual(tracked, ["u", "v", "w", "psi"])
        self.assertEqual(lags, (0, 5, 10, 20, 40))
        self.assertEqual(self._status("heli")[-1].level, DiagnosticStatus.OK)

    def test_2_each_bad_file_is_refused_with_an_error_and_no_gains(self, proc_info, proc_output, nodes):
        for ns, (file, _, needle) in REFUSED.items():
            with self.subTest(ns=ns):
                proc_info.assertWaitForShutdown(process=nodes[ns], timeout=60)
                proc_output.assertWaitFor(str(FILES[file]), process=nodes[ns], timeout=5, stream="stderr")
                self.g.spin_until(lambda ns=ns: bool(self._status(ns)), 5.0)
                status = self._status(ns)
                self.assertTrue(status and status[-1].level == DiagnosticStatus.ERROR, status)
                self.assertIn(needle, status[-1].message)
                self.assertIn(f"gains file {FILES[file]}", status[-1].message)
                self.assertNotIn("\n", status[-1].message)
        self.g.spin_until(lambda: False, 1.0)  # a late gains message would arrive meanwhile
        for ns in REFUSED:
            self.assertEqual(self.gains[ns], [], ns)


@launch_testing.post_shutdown_test()
class TestExitCodes(unittest.TestCase):
    def test_codes(self, proc_info, nodes):
        launch_testing.asserts.assertExitCodes(proc_info, process=nodes["heli"])
        for ns in REFUSED:
            launch_testing.asserts.assertExitCodes(proc_info, allowable_exit_codes=[1], process=nodes[ns])
