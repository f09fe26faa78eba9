"""controller_node: /heli/odom, /heli/flapping (optional), /heli/reference, /heli/gains -> /heli/cmd.

A timer at ``control_rate`` runs the controller core.  Before gains arrive it publishes nothing
(WARN); a state older than ``state_timeout`` (by this node's clock, at arrival) gives the
failsafe command (ERROR); malformed messages are dropped and counted on /diagnostics.
"""

from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from heli_lmi_ros import topics
from heli_lmi_ros.control import Controller
from heli_lmi_ros.diagnostics import controller_status
from heli_lmi_ros.messages import MessageError, flapping_to_ab, gains_from_msg, odometry_to_state, vector_from_msg
from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES, load_model
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for, qos

PARAMS = ("model_file", "control_rate", "state_timeout", "flapping_timeout", "failsafe_command")
NS = 1e9


class ControllerNode(HeliNode):
    def __init__(self) -> None:
        super().__init__("controller_node", PARAMS, read_only=("model_file", "control_rate"))
        p = self.params
        self.ctrl = Controller(
            load_model(p["model_file"] or None),
            1.0 / p["control_rate"],
            p["state_timeout"],
            p["flapping_timeout"],
            np.array(p["failsafe_command"]),
        )
        self.cmd_pub = self.create_publisher(Float64MultiArray, topics.CMD.name, qos(topics.CMD))
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, qos(topics.DIAGNOSTICS))
        self.create_subscription(Odometry, topics.ODOM.name, self._on_odom, qos(topics.ODOM))
        self.create_subscription(Vector3Stamped, topics.FLAPPING.name, self._on_flapping, qos(topics.FLAPPING))
        self.create_subscription(Float64MultiArray, topics.REFERENCE.name, self._on_reference, qos(topics.REFERENCE))
        self.create_subscription(Float64MultiArray, topics.GAINS.name, self._on_gains, qos(topics.GAINS))
        self.create_timer(1.0 / p["control_rate"], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)
        self.last_cmd = None
        self.last_status = ""

    def on_parameters_changed(self, names: set[str]) -> None:
        p = self.params
        self.ctrl.state_timeout, self.ctrl.flapping_timeout = p["state_timeout"], p["flapping_timeout"]
        self.ctrl.failsafe = np.array(p["failsafe_command"])

    def _t(self) -> float:
        return self.now_ns() / NS

    def _on_odom(self, msg: Odometry) -> None:
        try:
            x, _ = odometry_to_state(msg)
        except MessageError as exc:
            self.ctrl.reject(str(exc))
            return
        self.ctrl.update_state(x, self._t())

    def _on_flapping(self, msg: Vector3Stamped) -> None:
        try:
            ab, _ = flapping_to_ab(msg)
        except MessageError as exc:
            self.ctrl.reject(str(exc))
            return
        self.ctrl.update_flapping(ab, self._t())

    def _on_reference(self, msg: Float64MultiArray) -> None:
        if not self.ctrl.has_gains:
            return  # the layout is checked against the gains' tracked states
        try:
            self.ctrl.update_reference(vector_from_msg(msg, "reference", self.ctrl.tracked))
        except MessageError as exc:
            self.ctrl.reject(str(exc))

    def _on_gains(self, msg: Float64MultiArray) -> None:
        try:
            K, L, tracked = gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)
        except MessageError as exc:
            self.ctrl.reject(str(exc))
            self.get_logger().error(f"gains dropped: {exc}")
            return
        if self.ctrl.set_gains(K, L, tracked):
            self.get_logger().info(f"gains received for tracked states {tracked}")

    def _on_timer(self) -> None:
        cmd = self.ctrl.step(self._t())
        self.last_cmd = cmd
        if cmd.u is not None:
            self.cmd_pub.publish(FACTORY.vector_msg(cmd.u, "cmd", INPUT_NAMES))
        if cmd.status != self.last_status:  # report a change of state at once, not at the next 1 Hz tick
            self.last_status = cmd.status
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if self.last_cmd is not None:
            self.diag_pub.publish(FACTORY.diagnostics(self.now_ns(), [controller_status(self.ctrl, self.last_cmd)]))


def main(args: list[str] | None = None) -> int:
    return main_for(ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
