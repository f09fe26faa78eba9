"""reference_node: step targets shaped into r(t) on ``reference`` at ``control_rate``, engage and hold (vehicle ns).

The logic is :class:`heli_lmi_ros.runtime.engagement.Engagement`; this node feeds it the gains (their
arrival), the odometry (``odom``, the controller's state input, for the heading) and the
setpoints, and publishes its reference.  Nothing is published until the gains and a valid
odometry are in; then it HOLDS (every target 0, i.e. zero body velocities, and the heading held
at the heading measured when the hold began) until ``~/engage`` (std_srvs/Trigger) is called,
or at once with ``engage_on_start``.  Engaged, the targets come from ``scenario`` (time from
the engagement) until the first valid ``setpoint``, then from the newest setpoint; a heading
target is relative to the heading measured at engagement.  ``~/hold`` goes back to holding at
the heading measured then.  A call in the wrong mode answers ``success: false`` with the reason.

The published heading is absolute (the odometry's heading, unwrapped to stay continuous) in the
model's NED convention, whatever the odometry's axes.  Malformed odometry and setpoints are dropped
and counted (``rejected_<reason>`` on /diagnostics); setpoints are refused while holding.
"""

from __future__ import annotations

import sys

from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MessageError, odometry_to_state, vector_from_msg
from heli_lmi_ros.core.reference import ReferenceModel, omega_vector
from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for
from heli_lmi_ros.runtime.diagnostics import OK, REFERENCE, WARN
from heli_lmi_ros.runtime.engagement import WAITING, Engagement
from heli_lmi_ros.scenario_file import scenario_from
from heli_lmi_ros.settings import per_reference

PARAMS = (
    "tracked_states",
    "reference_omega",
    "control_rate",
    "scenario",
    "duration",
    "engage_on_start",
    "state_timeout",
)


class ReferenceNode(HeliNode):
    """The reference generator of the module docstring."""

    def __init__(self) -> None:
        super().__init__("reference_node", PARAMS, read_only=[n for n in PARAMS if n != "state_timeout"])
        p = self.params
        self.tracked = list(p["tracked_states"])
        self.idx = [STATE_NAMES.index(name) for name in self.tracked]
        omega = omega_vector(per_reference(p["reference_omega"], len(self.tracked)), len(self.tracked))
        self.engagement = Engagement(
            self.tracked,
            ReferenceModel(omega, 1.0 / p["control_rate"]),
            scenario_from(p, len(self.tracked)),
            p["engage_on_start"],
            p["state_timeout"],
        )
        self.mode = self.engagement.mode
        self.ref_pub = self.publisher(topics.REFERENCE)
        self.subscription(topics.SETPOINT, self._on_setpoint)
        self.subscription(topics.GAINS, self._on_gains)
        self.subscription(topics.ODOM, self._on_odom)
        self.create_service(Trigger, "~/engage", self._on_engage)
        self.create_service(Trigger, "~/hold", self._on_hold)
        self.create_timer(1.0 / p["control_rate"], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def on_parameters_changed(self, names: set[str]) -> None:
        """Apply ``state_timeout`` (the freshness an engagement needs)."""
        self.engagement.state_timeout = self.params["state_timeout"]

    def _t(self) -> float:
        return self.now_ns() / 1e9

    def _on_odom(self, msg: Odometry) -> None:
        try:
            x, _ = odometry_to_state(msg)
        except MessageError as exc:
            self.engagement.reject(str(exc))
            return
        self.engagement.observe(x[self.idx], self._t())
        self._mode_changed()

    def _on_setpoint(self, msg: Float64MultiArray) -> None:
        try:
            values = vector_from_msg(msg, "setpoint", self.tracked)
        except MessageError as exc:
            self.engagement.reject(str(exc))
            return
        self.engagement.offer_setpoint(values)

    def _on_gains(self, msg: Float64MultiArray) -> None:
        self.engagement.gains_arrived(self._t())
        self._mode_changed()

    def _on_engage(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._answer(response, *self.engagement.engage(self._t()))

    def _on_hold(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._answer(response, *self.engagement.hold(self._t()))

    def _answer(self, response: Trigger.Response, success: bool, message: str) -> Trigger.Response:
        # one severity per call site: rclpy refuses a logging call whose severity changes between calls
        if success:
            self.get_logger().info(message)
        else:
            self.get_logger().warning(message)
        response.success, response.message = success, message
        self._mode_changed()
        return response

    def _mode_changed(self) -> None:
        """Report a change of mode at once (and log it), not at the next 1 Hz tick."""
        if self.engagement.mode != self.mode:
            self.mode = self.engagement.mode
            self.get_logger().info(f"{self.engagement.source}; heading base {self.engagement.base:.4f} rad")
            self._publish_diagnostics()

    def _on_timer(self) -> None:
        r = self.engagement.step(self._t())
        if r is not None:
            self.ref_pub.publish(FACTORY.vector_msg(r, "reference", self.tracked))

    def _publish_diagnostics(self) -> None:
        e = self.engagement
        values = {
            "mode": e.mode,
            "source": e.source,
            "target": e.target.tolist(),
            "heading_base_rad": e.base,
            **{f"rejected_{k}": v for k, v in sorted(e.rejected.items())},
        }
        level = WARN if e.rejected or e.mode == WAITING else OK
        self.publish_statuses([(level, REFERENCE, e.source, values)])


def main(args: list[str] | None = None) -> int:
    """Run the reference node; return the exit code of :func:`main_for`."""
    return main_for(ReferenceNode, args)


if __name__ == "__main__":
    sys.exit(main())
