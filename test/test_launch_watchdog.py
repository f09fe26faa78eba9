"""The stale-state failsafe of controller_node on a real ROS 2 graph, on the node's clock and on the steady clock.

Controller nodes are launched without a plant: this test publishes their gains and states (and,
for the ``use_sim_time`` ones, /clock), then stops.  Both triggers are covered; ``state`` on both
executors, since there the staleness timers sleep until a state would go stale and re-arm
themselves (timer period changes, which each executor schedules in its own way).  Asserted: the
first failsafe comes at most ``TIMEOUT`` + ``LATE`` after the last state, then at the control
rate, with the ERROR on /diagnostics (``stale_on`` when the node's clock has stopped with
/clock); fresh states end it; a shortened ``state_timeout`` applies to a watchdog already
asleep on the old one.
Skipped, with the reason, where rclpy / launch_testing or the colcon-installed package are missing.
"""

from __future__ import annotations

import time
import unittest

import numpy as np
import pytest
from ros_env import NO_EVENTS, has_events_executor, require_ros

require_ros()

import launch_testing  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from launch import LaunchDescription  # noqa: E402
from launch_ros.actions import Node  # noqa: E402
from ros_graph import Graph  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES  # noqa: E402
from heli_lmi_ros.nodes.common import FACTORY, qos  # noqa: E402
from heli_lmi_ros.runtime.diagnostics import CONTROLLER  # noqa: E402
from heli_lmi_ros.topics import RECORD_DEPTH  # noqa: E402

RATE = 100.0  # Hz, control_rate of config/heli_lmi.yaml
TIMEOUT = 0.2  # s, state_timeout of every launched controller
LATE = 0.3  # s, allowance for the executors of two processes on 2 shared cores (0.36 s seen at load 4)
U = 0.5  # the state's u; with K[lon, u] = 1 the command's first entry (the failsafe's is 0)
STATUS_EVERY = 1.0  # s, the controller's /diagnostics period (steady clock)
#: namespace -> (control_trigger, executor, use_sim_time)
#: the events variant only where this rclpy has the EventsExecutor (not Jazzy's rclpy 7.1.3)
VARIANTS = [("timer", "single_threaded"), ("state", "single_threaded")]
if has_events_executor():
    VARIANTS.append(("state", "events"))
NODES = {
    f"{clock}_{trigger}_{executor}": (trigger, executor, clock == "sim")
    for clock in ("wall", "sim")
    for trigger, executor in VARIANTS
}


@pytest.mark.launch_test
def generate_test_description():
    config = f"{get_package_share_directory('heli_lmi_ros')}/config/heli_lmi.yaml"
    nodes = [
        Node(
            package="heli_lmi_ros",
            executable="controller_node",
            namespace=ns,
            parameters=[
                config,
                {"control_trigger": trigger, "executor": executor, "use_sim_time": sim, "state_timeout": TIMEOUT},
            ],
            output="screen",
        )
        for ns, (trigger, executor, sim) in NODES.items()
    ]
    return LaunchDescription([*nodes, launch_testing.actions.ReadyToTest()])


class TestWatchdog(unittest.TestCase):
    @unittest.skipUnless(has_events_executor(), NO_EVENTS)
    def test_0_the_events_executor_runs_a_controller(self):
        """The EventsExecutor variant is launched (its checks are the tests below, node by node)."""
        self.assertIn("wall_state_events", NODES)
        self.assertEqual(NODES["wall_state_events"], ("state", "events", False))

    @classmethod
    def setUpClass(cls):
        cls.g = Graph("watchdog_test")
        node = cls.g.node
        cls.cmds, cls.counted, cls.odom_pubs, cls.ref_pubs = {}, {}, {}, {}
        K = np.zeros((len(INPUT_NAMES), len(STATE_NAMES) + 4))
        K[0, STATE_NAMES.index("u")] = 1.0
        gains = FACTORY.gains(
            K,
            np.zeros((4, 4)),
            INPUT_NAMES,
            [*STATE_NAMES, "int_u", "int_v", "int_w", "int_psi"],
            ["u", "v", "w", "psi"],
        )
        cls.gains_pubs = []
        for ns in NODES:
            cls.cmds[ns] = cls.g.collect(topics.CMD, f"/{ns}/cmd", convert=lambda m: (time.monotonic(), m.data[0]))
            # Counted on a history deep enough that this process loses none while it stalls (the table's 10
            # is 0.1 s of commands); the timed checks keep the table's, whose backlog (at most 10, so the
            # lag of a receive time) stays short.
            cls.counted[ns] = cls.g.collect(topics.CMD, f"/{ns}/cmd", convert=lambda m: m.data[0], depth=RECORD_DEPTH)
            pub = node.create_publisher(FACTORY.cls(topics.GAINS.msgtype), f"/{ns}/gains", qos(topics.GAINS))
            pub.publish(gains)
            cls.gains_pubs.append(pub)
            cls.odom_pubs[ns] = node.create_publisher(FACTORY.cls(topics.ODOM.msgtype), f"/{ns}/odom", qos(topics.ODOM))
            # the controller commands only once a reference for its gains has come (the heading origin)
            cls.ref_pubs[ns] = node.create_publisher(
                FACTORY.cls(topics.REFERENCE.msgtype), f"/{ns}/reference", qos(topics.REFERENCE)
            )
        cls.clock_pub = node.create_publisher(FACTORY.cls(topics.CLOCK.msgtype), topics.CLOCK.name, qos(topics.CLOCK))
        cls.sim_ns = 1_000_000_000_000  # simulated time, advanced with the states
        cls.sent = 0
        cls.diags = cls.g.collect(topics.DIAGNOSTICS)

    @classmethod
    def tearDownClass(cls):
        cls.g.close()

    def states(self, seconds: float, clock: bool = True, odom: bool = True) -> float:
        """Publish a state to every node (and /clock) at RATE for ``seconds``; monotonic time of the last.

        The states sent are counted in ``sent``.
        """
        x = np.zeros(len(STATE_NAMES))
        x[STATE_NAMES.index("u")] = U
        due = end = last = time.monotonic()
        end += seconds
        while due < end:
            if clock:
                self.tick_clock()
            if odom:
                for pub in self.odom_pubs.values():
                    pub.publish(FACTORY.odometry(x, self.sim_ns))
                for pub in self.ref_pubs.values():
                    pub.publish(FACTORY.vector_msg(np.zeros(4), "reference", ["u", "v", "w", "psi"]))
                last = time.monotonic()
                type(self).sent += 1
            # Behind (this process starved), the ticks missed are skipped, not sent in a burst: a sim-time
            # node takes the newest /clock (depth 1) but the oldest of its queued states (depth 5), so a
            # burst would age its state by the burst's simulated time and give a failsafe.
            due = max(due, time.monotonic()) + 1.0 / RATE
            while time.monotonic() < due:
                self.g.spin_once(max(0.0, due - time.monotonic()))
        return last

    def tick_clock(self) -> None:
        """Advance simulated time by one control period and publish it on /clock."""
        type(self).sim_ns += round(1e9 / RATE)  # on the class: every test method has an instance of its own
        sec, nanosec = divmod(self.sim_ns, 10**9)
        self.clock_pub.publish(FACTORY.cls(topics.CLOCK.msgtype)(clock=Time(sec=sec, nanosec=nanosec)))

    def idle(self, seconds: float) -> None:
        self.g.spin_until(lambda: False, seconds)

    def check_failsafe(self, ns: str, last: float) -> None:
        """The first failsafe TIMEOUT after ``last``, then at the control rate."""
        failsafe = [t for t, u in self.cmds[ns] if t > last and u == 0.0]
        after = [(round(t - last, 3), u) for t, u in self.cmds[ns] if t > last]
        self.assertTrue(failsafe, f"{ns}: no failsafe; the last of {len(after)} commands after (s, u): {after[-5:]}")
        # Not bounded below: a node starved of CPU (load 10 on the 2 cores) may see a state this test
        # sent before the last as its last one.
        delay = failsafe[0] - last
        self.assertLessEqual(delay, TIMEOUT + LATE, f"{ns}: failsafe {delay:.3f} s after the last state")
        # At the control rate: 50 in 0.5 s; under load (a single-threaded sim-time timer) 14 were seen,
        # while a watchdog left asleep would send one per TIMEOUT (2 or 3).
        window = [t for t in failsafe if t <= failsafe[0] + 0.5]
        self.assertGreater(len(window), 0.2 * RATE * 0.5, f"{ns}: {len(window)} failsafe commands in 0.5 s")

    def stale_errors(self, with_stale_on: bool) -> set[str]:
        """Namespaces with an ERROR stale_state status, with (or without) the steady clock's ``stale_on``."""
        return {
            s.name.split("(/")[-1].rstrip(")")
            for d in self.diags
            for s in d.status
            if s.name.startswith(CONTROLLER)
            and s.level == DiagnosticStatus.ERROR
            and "stale_state" in s.message
            and any(kv.key == "stale_on" for kv in s.values) == with_stale_on
        }

    def flowing(self) -> set[str]:
        """Namespaces whose commands both readers of this process take, the last one the state's."""
        return {ns for ns, c in self.cmds.items() if c and c[-1][1] == U and self.counted[ns]}

    def drain(self) -> None:
        """Stop the states (/clock runs on) until every node's failsafe has reached the counting readers.

        A node's commands arrive in the order it sent them, so its failsafe marks the end of what it sent
        from the states before, however far behind this process (its single-threaded spin serves the
        subscriptions in their order, so the last namespaces' commands wait longest) has fallen.
        """
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not all(c and c[-1] == 0.0 for c in self.counted.values()):
            self.states(0.1, odom=False)

    def test_1_commands_flow(self):
        end = time.monotonic() + 60.0  # the nodes' start-up, discovery, the gains
        self.states(2.0, odom=False)  # /clock first: a state before it would be stamped with the wall clock
        # Both readers of every node matched: each is discovered on its own, and a reader that matches late
        # would count none (or part) of the window below.
        while time.monotonic() < end and self.flowing() != set(NODES):
            self.states(0.2)
        self.assertEqual(self.flowing(), set(NODES), "no commands")
        self.drain()
        for cmds in self.counted.values():
            cmds.clear()
        sent, start = self.sent, time.monotonic()
        self.states(2.0)
        while self.sent - sent <= 0.5 * RATE * 2.0 and time.monotonic() - start < 8.0:
            self.states(0.5)  # this process starved by the load: on until it has sent enough states to tell
        window, sent = time.monotonic() - start, self.sent - sent
        self.drain()
        # Each node: failsafes until the first state (timer mode), the states' commands, failsafes once
        # they are stale; a failsafe among the states' commands would break the run of U.
        runs = {ns: "".join("U" if u == U else "0" if u == 0.0 else "?" for u in c) for ns, c in self.counted.items()}
        # One command per state (and tick) sent, fewer only by those a starved controller skips, more by
        # TIMEOUT's in timer mode; a timer left asleep would send one per TIMEOUT (10 in the 2 s).  More
        # than a quarter of the states sent: 3/4 lost to the load allowed, while the 2 s at RATE (200, the
        # states a quiet machine sends) keep that a factor 5 above the sleeping timer's; a window that the
        # load stretched must still hold twice the sleeping timer's commands in it.
        self.assertGreater(sent, 0.5 * RATE * 2.0, "this process sent too few states to tell")
        asleep = window / TIMEOUT
        counts = {ns: run.count("U") for ns, run in runs.items()}
        for ns, run in runs.items():
            self.assertRegex(run, r"^0*U+0+$", f"{ns}: the commands in order (U: the state's, 0: failsafe)")
            self.assertGreater(
                counts[ns], max(0.25 * sent, 2.0 * asleep), f"{ns}: {counts} of {sent} states sent in {window:.1f} s"
            )

    def test_2_stale_state_on_the_nodes_clock(self):
        """/clock keeps running: the node-clock timer sends the failsafe (no ``stale_on``)."""
        self.diags.clear()
        last = self.states(1.0)
        self.states(1.0, odom=False)
        for ns in NODES:
            self.check_failsafe(ns, last)
        # A sim-time node's clock is this process's /clock: when this process stalls for more than the
        # watchdog's period of grace, the steady-clock watchdog speaks first (stale_on), and its status
        # is sent at once; the node-clock one (no stale_on) follows in the next periodic status.
        end = time.monotonic() + STATUS_EVERY + LATE
        while time.monotonic() < end and self.stale_errors(with_stale_on=False) != set(NODES):
            self.states(0.1, odom=False)
        self.assertEqual(self.stale_errors(with_stale_on=False), set(NODES))
        self.check_recovery()

    def check_recovery(self) -> None:
        """Fresh states: every node back to the state's command, no failsafe LATE after the first state."""
        first = time.monotonic()
        self.states(1.0)
        # The commands this process has not taken yet (it may have fallen behind): LATE more of states.
        end = time.monotonic() + LATE
        while time.monotonic() < end and not all(c and c[-1][1] == U for c in self.cmds.values()):
            self.states(0.05)
        for ns, cmds in self.cmds.items():
            late_failsafe = [t - first for t, u in cmds if t > first + LATE and u == 0.0]
            self.assertEqual(late_failsafe, [], f"{ns}: failsafe after fresh states")
            self.assertEqual(cmds[-1][1], U, f"{ns}: the last command, {cmds[-1][0] - first:.3f} s into the recovery")

    def test_3_stopped_clock_gives_the_failsafe_on_the_steady_clock(self):
        self.diags.clear()
        last = self.states(1.0)
        self.idle(1.0)  # states and /clock off
        for ns in NODES:
            self.check_failsafe(ns, last)
        sims = {ns for ns, (_, _, sim) in NODES.items() if sim}
        self.assertEqual(self.stale_errors(with_stale_on=True), sims)
        self.assertEqual(self.stale_errors(with_stale_on=False), set(NODES) - sims)
        self.check_recovery()

    def test_4_a_shorter_timeout_applies_to_a_sleeping_watchdog(self):
        for ns in NODES:
            self.assertTrue(self.g.set_double(f"/{ns}/controller_node", "state_timeout", 5.0).successful)
        self.states(1.0)  # the state-mode timers now sleep until 5 s after a state
        for ns in NODES:
            self.assertTrue(self.g.set_double(f"/{ns}/controller_node", "state_timeout", TIMEOUT).successful)
        last = self.states(0.05)
        self.idle(1.0)
        for ns in NODES:
            self.check_failsafe(ns, last)
        self.check_recovery()


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    def test_every_node_exits_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
