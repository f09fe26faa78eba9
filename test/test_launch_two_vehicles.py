"""Two helicopters side by side in one graph (namespaces heli1, heli2): each tracks its own reference.

heli1 runs the default configuration on rclpy's EventsExecutor (``executor: events``; single-threaded where
rclpy has none); heli2 the
event-driven controller (``control_trigger: state``, multi-threaded executor, state and control at
100 Hz) on a plant publishing REP-103 ENU/FLU
odometry.  No cross-talk: each plant settles at its own vehicle's step, the default namespace is
empty, and each vehicle's topics have exactly its own publishers.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import tempfile
import unittest
from pathlib import Path

import pytest
import yaml
from ros_env import NO_EVENTS, has_events_executor, require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch.actions import GroupAction, IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.bag.messages import odometry_to_state  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import CONTROLLER  # noqa: E402

SHARE = get_package_share_directory("heli_lmi_ros")
#: Each vehicle's u step (m/s) and its own settings over config/heli_lmi.yaml.
VEHICLES = {
    # the EventsExecutor where this rclpy has it (not Jazzy's rclpy 7.1.3, which gets the single-threaded one)
    "heli1": (3.0, {"executor": "events" if has_events_executor() else "single_threaded"}),
    "heli2": (
        -2.0,
        {
            "control_trigger": "state",
            "executor": "multi_threaded",
            "control_rate": 100.0,
            "sim_rate": 100.0,
            "odom_frame_convention": "enu",
        },
    ),
}


def _config(ns: str, step: float, extra: dict, tmp: Path) -> str:
    scenario = tmp / f"{ns}_scenario.yaml"
    scenario.write_text(yaml.safe_dump({"duration": 600.0, "steps": [{"t": 1.0, "target": [step, 0.0, 0.0, 0.0]}]}))
    params = yaml.safe_load(Path(SHARE, "config", "heli_lmi.yaml").read_text())["/**"]["ros__parameters"]
    params.update(scenario=str(scenario), **extra)
    path = tmp / f"{ns}.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    return str(path)


@pytest.mark.launch_test
def generate_test_description():
    tmp = Path(tempfile.mkdtemp())
    groups = [
        GroupAction(
            [
                IncludeLaunchDescription(
                    PythonLaunchDescriptionSource(f"{SHARE}/launch/closed_loop.launch.py"),
                    launch_arguments={
                        "record": "false",
                        "namespace": ns,
                        "config": _config(ns, step, extra, tmp),
                    }.items(),
                )
            ]
        )
        for ns, (step, extra) in VEHICLES.items()
    ]
    return LaunchDescription([*groups, launch_testing.actions.ReadyToTest()])


class TestTwoVehicles(unittest.TestCase):
    @unittest.skipUnless(has_events_executor(), NO_EVENTS)
    def test_0_heli1_runs_on_the_events_executor(self):
        """heli1's controller is launched with ``executor: events`` (its tracking is test_1's)."""
        self.assertEqual(VEHICLES["heli1"][1]["executor"], "events")

    @classmethod
    def setUpClass(cls):
        cls.g = Graph("two_vehicles_test")
        cls.u = {
            ns: cls.g.collect(topics.ODOM, topics.ODOM.name_in(ns), lambda m: odometry_to_state(m)[0][0])
            for ns in VEHICLES
        }
        cls.cmds = {ns: cls.g.collect(topics.CMD, topics.CMD.name_in(ns)) for ns in VEHICLES}
        cls.default_cmds = cls.g.collect(topics.CMD)
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def test_1_each_vehicle_tracks_its_own_step(self):
        def settled():
            return all(
                self.u[ns] and abs(self.u[ns][-1] - step) < 0.02 * abs(step) for ns, (step, _) in VEHICLES.items()
            )

        self.assertTrue(
            self.g.spin_until(settled, 150.0),
            f"u: { {ns: self.u[ns][-1] if self.u[ns] else None for ns in VEHICLES} }, targets "
            f"{ {ns: s for ns, (s, _) in VEHICLES.items()} }",
        )
        self.assertTrue(all(len(self.cmds[ns]) > 100 for ns in VEHICLES))

    def test_2_no_cross_talk(self):
        self.assertEqual(self.default_cmds, [], "something published on the default namespace's cmd")
        node = self.g.node
        for ns in VEHICLES:
            for spec, publisher in ((topics.ODOM, "plant_sim_node"), (topics.CMD, "controller_node")):
                infos = node.get_publishers_info_by_topic(spec.name_in(ns))
                self.assertEqual([(i.node_namespace, i.node_name) for i in infos], [(f"/{ns}", publisher)])
        names = {s.name for d in self.diags for s in d.status}
        self.assertTrue({f"{CONTROLLER} (/{ns})" for ns in VEHICLES} <= names, names)


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
