"""controller.launch.py on a vehicle with its own estimator: holds until engaged, then steps relative to its heading.

The "vehicle" is plant_sim_node outside the heli namespace, starting at heading psi = 3.0 rad
(NED), publishing REP-103 ENU/FLU odometry on /ext/odom and taking commands on /ext/cmd; the
launch file's remapping arguments connect it.  With ``scenario:=paper`` (and ``engage_on_start``
at its default, false) the controller flies from the gains on but holds: zero velocity and
psi = 3.0, no step and no yaw toward 0.  After ``/heli/reference_node/engage`` it follows the
paper's steps, the heading to 3.0 + pi/8 (= -2.89 in the odometry: across +-pi), every command
within the design's certificate: the paper's step is on the boundary of the step set c^T R c <= 1,
so ``max_t |u_i(t)|`` is at most the certified ``step_set_bound`` of channel i (synthesis_node's
/diagnostics) times ``sqrt(c^T R c)`` = 1.  Yawing the long way round (-(2 pi - pi/8)) would be a
step of ``sqrt(c^T R c)`` = 7.5, far outside it.  Calls in the wrong mode are refused with their
reason.  The recorder records the remapped topics.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import ast
import math
import tempfile
import time
import unittest
from pathlib import Path

import numpy as np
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
from heli_lmi_ros.bag.messages import odometry_to_state  # noqa: E402
from heli_lmi_ros.bag.recording import read_bag  # noqa: E402
from heli_lmi_ros.core.reference import paper_scenario  # noqa: E402
from heli_lmi_ros.model.hover import INPUT_NAMES  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import SYNTHESIS  # noqa: E402
from heli_lmi_ros.runtime.law import wrap_angle  # noqa: E402
from heli_lmi_ros.settings import load_config, reference_R  # noqa: E402

SHARE = get_package_share_directory("heli_lmi_ros")
BAG = Path(tempfile.mkdtemp()) / "controller_bag"
EXT = {"odom": "/ext/odom", "flapping": "/ext/flapping", "cmd": "/ext/cmd"}
PSI0 = 3.0  # rad, the vehicle's heading at start (NED)
STEP = paper_scenario().targets[0]
REF_NODE = f"/{topics.DEFAULT_NAMESPACE}/reference_node"
#: sqrt(c^T R c) of the step, R of the launch's config (eq. 25): 1, the boundary of the step set
STEP_SCALE = math.sqrt(STEP @ reference_R(load_config(f"{SHARE}/config/heli_lmi.yaml")) @ STEP)


@pytest.mark.launch_test
def generate_test_description():
    controller = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(f"{SHARE}/launch/controller.launch.py"),
        launch_arguments={
            "odom_topic": EXT["odom"],
            "flapping_topic": EXT["flapping"],
            "cmd_topic": EXT["cmd"],
            "scenario": "paper",
            "record": "true",
            "bag_path": str(BAG),
        }.items(),
    )
    vehicle = Node(
        package="heli_lmi_ros",
        executable="plant_sim_node",
        namespace="vehicle",
        # 200 Hz, an estimator's rate: a state at most 5 ms old, inside the control period of computation
        # delay the design models (the graph's own here), at 2/5 of the 500 Hz default's CPU (and bag)
        parameters=[{"odom_frame_convention": "enu", "initial_heading": PSI0, "sim_rate": 200.0}],
        remappings=list(EXT.items()),
        output="screen",
    )
    return LaunchDescription([controller, vehicle, launch_testing.actions.ReadyToTest()])


class TestController(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("controller_launch_test")
        cls.odom = cls.g.collect(
            topics.ODOM, EXT["odom"], convert=lambda m: (m.header.frame_id, odometry_to_state(m)[0])
        )
        cls.cmds = cls.g.collect(topics.CMD, EXT["cmd"], convert=lambda m: list(m.data))
        cls.refs = cls.g.collect(topics.REFERENCE, convert=lambda m: list(m.data))
        cls.default_cmds = cls.g.collect(topics.CMD)
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def _wait(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.g.spin_until(lambda: time.monotonic() > end, seconds + 1.0)

    def certified_peaks(self) -> np.ndarray:
        """Return the synthesis status's ``step_set_bound``: the certified worst |u_i| over the step set."""
        for d in reversed(self.diags):
            for st in d.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name.startswith(SYNTHESIS) and "step_set_bound" in values:
                    return np.array(ast.literal_eval(values["step_set_bound"]))
        raise AssertionError("no synthesis status with step_set_bound on /diagnostics")

    def test_it_holds_until_engaged_then_follows_the_steps_relative_to_its_heading(self):
        self.assertTrue(self.g.spin_until(lambda: self.cmds and self.refs, 90.0), f"no command on {EXT['cmd']}")
        self.assertEqual(self.odom[-1][0], "odom")  # the vehicle speaks REP-103
        # Holding: longer than the scenario's 1 s offset, and nothing moves.
        self._wait(4.0)
        x = self.odom[-1][1]
        self.assertLess(max(abs(x[0]), abs(x[1]), abs(x[8])), 0.01, f"moved while holding: u v w = {x[[0, 1, 8]]}")
        self.assertLess(abs(wrap_angle(x[10] - PSI0)), 0.01, f"psi = {x[10]} while holding {PSI0}")
        for r in self.refs:
            self.assertAlmostEqual(r[3], PSI0, delta=1e-6)  # the heading of the vehicle, not 0
            self.assertLess(max(map(abs, r[:3])), 1e-6)
        self.assertLess(max(abs(c[3]) for c in self.cmds), 0.05, "pedal while holding")
        # Wrong mode: refused with the reason.
        res = self.g.trigger(f"{REF_NODE}/hold")
        self.assertFalse(res.success)
        self.assertIn("already holding", res.message)
        # Engage: the paper's steps relative to psi = 3.0.
        res = self.g.trigger(f"{REF_NODE}/engage")
        self.assertTrue(res.success, res.message)
        self.assertIn("engaged at heading 3.0", res.message)
        res = self.g.trigger(f"{REF_NODE}/engage")
        self.assertFalse(res.success)
        self.assertIn("already engaged", res.message)

        def tracked():
            x = self.odom[-1][1]
            return abs(x[0] - STEP[0]) < 0.02 * STEP[0] and abs(wrap_angle(x[10] - PSI0 - STEP[3])) < 0.01

        ok = self.g.spin_until(tracked, 60.0)
        x = self.odom[-1][1]
        self.assertTrue(ok, f"u = {x[0]}, psi = {x[10]} (target {STEP[0]}, {wrap_angle(PSI0 + STEP[3])})")
        self.assertLess(x[10], 0.0)  # the odometry's heading went through +-pi ...
        self.assertAlmostEqual(self.refs[-1][3], PSI0 + STEP[3], delta=0.01)  # ... the reference did not
        peaks = np.abs(np.array(self.cmds)).max(axis=0)
        bounds = self.certified_peaks() * STEP_SCALE
        # ped: yawing the long way round would exceed its bound several times over
        for name, peak, bound in zip(INPUT_NAMES, peaks, bounds, strict=True):
            self.assertLessEqual(peak, bound, f"{name}: peak |u| {peak:.4f} above the certified {bound:.4f}")
        # Hold back: zero velocity at the heading of that moment.
        res = self.g.trigger(f"{REF_NODE}/hold")
        self.assertTrue(res.success, res.message)
        self.assertTrue(self.g.spin_until(lambda: abs(self.odom[-1][1][0]) < 0.1, 30.0), "no hover after hold")
        self.assertLess(abs(wrap_angle(self.odom[-1][1][10] - PSI0 - STEP[3])), 0.02)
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
