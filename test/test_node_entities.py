"""controller_node's executor entities: the state path without rclpy's default QoS event handlers.

Each default handler is a waitable the single-threaded executor handles at every spin; the node leaves them
out on odom and flapping (best effort, volatile: every publisher's QoS serves them) and on cmd and
/diagnostics (a mismatched subscriber warns on its side), and keeps them on the reliable inputs, where
they are the node's only warning of a mismatch.  Skipped, with the reason, where rclpy or the
colcon-installed package are missing.
"""

from __future__ import annotations

from ros_env import loopback_dds, require_ros

require_ros()

import rclpy  # noqa: E402

from heli_lmi_ros import topics  # noqa: E402
from heli_lmi_ros.nodes.controller_node import ControllerNode  # noqa: E402


def test_the_state_path_has_no_default_event_handlers_and_the_reliable_inputs_keep_theirs():
    """Handlers per entity of a started controller_node, as rclpy lists them."""
    loopback_dds()
    rclpy.init(args=["--ros-args", "-r", "__ns:=/test_node_entities"])
    try:
        node = ControllerNode()
        node.publish_statuses([])  # the /diagnostics publisher is made on first use
        handlers = {s.topic_name.rsplit("/", 1)[-1]: s.event_handlers for s in node.subscriptions}
        assert handlers[topics.ODOM.relative] == [] and handlers[topics.FLAPPING.relative] == []
        assert handlers[topics.REFERENCE.relative] and handlers[topics.GAINS.relative]
        assert node.cmd_pub.event_handlers == [] and node._diag_pub.event_handlers == []
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_the_kinematic_compensation_parameter_reaches_the_controller():
    """controller_node's read-only ``kinematic_compensation``: off by default, on from the command line."""
    loopback_dds()
    for value, expected in ((None, False), ("true", True)):
        args = ["--ros-args", "-r", "__ns:=/test_node_entities"]
        rclpy.init(args=args if value is None else [*args, "-p", f"kinematic_compensation:={value}"])
        try:
            node = ControllerNode()
            assert node.params["kinematic_compensation"] is expected
            assert (node.ctrl.kinematics is not None) is expected
            node.destroy_node()
        finally:
            rclpy.try_shutdown()
