"""closed_loop.launch.py with plant_model:=nonlinear on a real ROS 2 graph: the trim subtracted, the steps tracked.

plant_sim_node integrates the nonlinear helicopter and publishes the deviation from its hover trim (the
linear plant's convention), so the first odometry, at the trim, is zero: no 4.76 deg of trim roll.  The
paper's steps are then flown with the plant finite, u settled on its step, no command saturated, and the
tracking error bounded by the embedded run's on the same plant with :data:`SLACK_S`
more loop delay (computed here, before the launch, from the same defaults), checked without a clock: the
reference (Float64MultiArray, no stamp) could only be stamped on receipt by this test, which a loaded
machine delays by more than the error measured.  Since the reference rises monotonically to the step c,
``r <= c`` (componentwise in sign(c)), so the overshoot ``max_t sign(c) x(t) - |c|`` is at most the peak
``|x - r|``: the graph's overshoot must not exceed the embedded run's peak tracking error.

Why the extra delay: the embedded loop's delay is the modelled one (servo transport plus one control
period); the graph's adds the state's age, the executors' scheduling and the transport, about 30 ms on the
shared 2-core machine at load 11, with jitter (w overshoots by 0.05 m/s on the graph, by 0.001 in the
embedded run at any constant extra delay up to 50 ms).  SLACK_S allows five control periods (the embedded
loop goes unstable with about 100 ms more).  The nodes run on the plant's /clock (``use_sim_time``), one
plant step a tick: on the wall clock a starved plant catches up in bursts of steps, and one such run
diverged.  Failsafe commands are not counted: the controller's steady-clock watchdog sends them whenever the
machine starves the plant for ``state_timeout`` of wall time (25 in one run at load 13).

Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import unittest
from dataclasses import replace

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
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.bag.messages import MessageError, odometry_to_state  # noqa: E402
from heli_lmi_ros.core.reference import paper_scenario  # noqa: E402
from heli_lmi_ros.model.hover import STATE_NAMES  # noqa: E402
from heli_lmi_ros.pipeline import build_design, run_synthesis  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import CONTROLLER, PLANT  # noqa: E402
from heli_lmi_ros.settings import load_config  # noqa: E402
from heli_lmi_ros.sim.embedded import run_closed_loop  # noqa: E402
from heli_lmi_ros.sim.nonlinear_plant import build_plant  # noqa: E402

SHARE = get_package_share_directory("heli_lmi_ros")
PARAMS = {**load_config(f"{SHARE}/config/heli_lmi.yaml"), "plant_model": "nonlinear"}
STEP = paper_scenario().targets[0]
TRACKED = [STATE_NAMES.index(n) for n in PARAMS["tracked_states"]]
#: The graph's loop delay beyond the embedded run's modelled one, at most: five control periods, s.
SLACK_S = 5.0 / PARAMS["control_rate"]


def _overshoot(x: np.ndarray) -> np.ndarray:
    """Return ``max_t sign(c) x(t) - |c|`` per tracked channel of states x (k, n): the overshoot beyond the step c."""
    return (x[:, TRACKED] * np.sign(STEP)).max(axis=0) - np.abs(STEP)


def _embedded_peak_error(extra_delay: float) -> np.ndarray:
    """Return the embedded run's peak |x - r| per tracked channel on the nonlinear plant, its delay lengthened."""
    actuator = replace(DESIGN.loop.actuator, actuator_delay=DESIGN.loop.actuator.actuator_delay + extra_delay)
    plant = build_plant(PARAMS, DESIGN.model, 1.0 / PARAMS["sim_rate"], actuator)
    run = run_closed_loop(PARAMS, None, DESIGN, GAINS, plant)
    return np.abs(run.x[:, run.tracked_index] - run.r).max(axis=0)


DESIGN = build_design(PARAMS)
GAINS = run_synthesis(DESIGN, arbitrary_references=False)  # what synthesis_node solves, before the launch
BOUND = _embedded_peak_error(SLACK_S)


@pytest.mark.launch_test
def generate_test_description():
    loop = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(f"{SHARE}/launch/closed_loop.launch.py"),
        # on the plant's /clock: one plant step a tick however loaded the machine, as the embedded run steps
        launch_arguments={"record": "false", "plant_model": "nonlinear", "use_sim_time": "true"}.items(),
    )
    return LaunchDescription([loop, launch_testing.actions.ReadyToTest()])


def _state(msg) -> tuple[np.ndarray, int]:
    """Return the odometry's state and stamp, NaN for a non-finite one (a diverged plant, reported by the test)."""
    try:
        return odometry_to_state(msg)
    except MessageError:
        return np.full(len(STATE_NAMES), np.nan), msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


class TestNonlinearLoop(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.g = Graph("nonlinear_loop_test")
        cls.odom = cls.g.collect(topics.ODOM, convert=_state, depth=1000)
        cls.refs = cls.g.collect(topics.REFERENCE, convert=lambda m: np.array(m.data), depth=100)
        cls.diags = cls.g.collect(topics.DIAGNOSTICS, depth=100)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def _values(self, name: str) -> dict[str, str]:
        for d in reversed(self.diags):
            for s in d.status:
                if s.name.startswith(name):
                    return {kv.key: kv.value for kv in s.values}
        raise AssertionError(f"no {name} status on /diagnostics")

    def test_1_the_plant_publishes_the_deviation_from_its_trim(self):
        self.assertTrue(self.g.spin_until(lambda: self.odom and self.diags, 60.0), "no odometry")
        x0, _ = self.odom[0]
        # at rest at the trim (roll 4.76 deg = 0.083 rad): the deviation is the trim residual's drift and the
        # steps' rounding, < 1e-10 over the first minute (test_nonlinear_plant's bound), against 0.083 rad
        self.assertLess(np.abs(x0).max(), 1e-9, f"first odometry {x0}")
        self.assertTrue(
            self.g.spin_until(lambda: any(s.name.startswith(PLANT) for d in self.diags for s in d.status), 5.0)
        )
        self.assertEqual(self._values(PLANT)["plant_model"], "nonlinear")

    def test_2_the_steps_are_tracked_as_in_the_embedded_run_without_saturation(self):
        # the reference reaches the step (1 s after engagement) and the loop settles: 12 s of the 20 s scenario
        self.assertTrue(self.g.spin_until(lambda: self.refs and np.abs(self.refs[-1] - STEP).max() < 1e-3, 180.0))
        t_end = self.odom[-1][1] + 12e9
        self.g.spin_until(lambda: self.odom[-1][1] > t_end, 120.0)  # wall s: simulated time may run slow
        self.assertTrue(all(np.all(np.isfinite(x)) for x, _ in self.odom), "the plant diverged")
        over = _overshoot(np.array([x for x, _ in self.odom]))
        for name, o, b in zip(PARAMS["tracked_states"], over, BOUND, strict=True):
            self.assertLessEqual(o, b, f"{name}: overshoot {o:.4f} on the graph, embedded peak |x - r| {b:.4f}")
        self.assertLess(abs(self.odom[-1][0][TRACKED[0]] - STEP[0]), 0.02 * STEP[0])  # u settled on the step
        ctrl = self._values(CONTROLLER)
        self.assertEqual(int(ctrl["saturated_commands"]), 0)
        print(f"overshoot on the graph {over.round(4)}, bound {BOUND.round(4)}, raw {ctrl['peak_abs_raw_command']}")


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
