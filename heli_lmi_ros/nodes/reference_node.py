"""reference_node: shapes step targets into r(t) on ``reference`` at ``control_rate`` (vehicle namespace).

Targets come from the ``scenario`` parameter until the first valid message on ``setpoint``;
from then on the newest setpoint holds.  Scenario time starts when the first gains appear on
``gains`` (latched), so the loop meets the steps with its controller running; until then the
target is hover (zero).
"""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np
from std_msgs.msg import Float64MultiArray

from heli_lmi_ros import topics
from heli_lmi_ros.diagnostics import REFERENCE
from heli_lmi_ros.messages import OK, WARN, MessageError, vector_from_msg
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for
from heli_lmi_ros.reference import ReferenceModel, omega_vector, scenario_from
from heli_lmi_ros.settings import per_reference

PARAMS = ("tracked_states", "reference_omega", "control_rate", "scenario", "duration")


class ReferenceNode(HeliNode):
    """The reference generator of the module docstring."""

    def __init__(self) -> None:
        super().__init__("reference_node", PARAMS, read_only=PARAMS)
        p = self.params
        self.tracked = list(p["tracked_states"])
        omega = omega_vector(per_reference(p["reference_omega"], len(self.tracked)), len(self.tracked))
        self.refm = ReferenceModel(omega, 1.0 / p["control_rate"])
        self.scenario = scenario_from(p, len(self.tracked))
        self.target = np.zeros(len(self.tracked))
        self.from_setpoint = False
        self.rejected: Counter = Counter()
        self.t0_ns: int | None = None
        self.ref_pub = self.publisher(topics.REFERENCE)
        self.subscription(topics.SETPOINT, self._on_setpoint)
        self.subscription(topics.GAINS, self._on_gains)
        self.create_timer(1.0 / p["control_rate"], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def _on_setpoint(self, msg: Float64MultiArray) -> None:
        try:
            self.target = vector_from_msg(msg, "setpoint", self.tracked)
        except MessageError as exc:
            self.rejected[str(exc)] += 1
            return
        self.from_setpoint = True

    def _on_gains(self, msg: Float64MultiArray) -> None:
        if self.t0_ns is None:
            self.t0_ns = self.now_ns()

    def _on_timer(self) -> None:
        now = self.now_ns()
        if not self.from_setpoint and self.scenario is not None and self.t0_ns is not None:
            self.target = self.scenario.target_at((now - self.t0_ns) / 1e9)
        self.ref_pub.publish(FACTORY.vector_msg(self.refm.r, "reference", self.tracked))
        self.refm.step(self.target)

    def _publish_diagnostics(self) -> None:
        source = "setpoint" if self.from_setpoint else ("scenario" if self.scenario is not None else "none (hover)")
        values = {
            "target": self.target.tolist(),
            "source": source,
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
        }
        level = WARN if self.rejected else OK
        self.publish_statuses([(level, REFERENCE, f"targets from {source}", values)])


def main(args: list[str] | None = None) -> int:
    """Run the reference node; return the exit code of :func:`main_for`."""
    return main_for(ReferenceNode, args)


if __name__ == "__main__":
    sys.exit(main())
