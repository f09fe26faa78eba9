"""synthesis_node: computes K, L at start-up, latches them on /heli/gains, reports on /diagnostics.

Infeasible or invalid: logs the one-line reason, publishes an ERROR diagnostic, no gains, and
exits with status 1.  ``~/synthesize`` (std_srvs/Trigger) re-runs with the current parameters.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from std_srvs.srv import Trigger

from heli_lmi_ros import topics
from heli_lmi_ros.design import build_design, run_synthesis
from heli_lmi_ros.diagnostics import synthesis_status
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for

PARAMS = (
    "model_file",
    "mode",
    "tau1",
    "tau1_min",
    "tau1_max",
    "invariant_scale",
    "lambda_split",
    "reference_bounds",
    "tracked_states",
    "error_weight",
    "integral_weight",
    "control_weight",
    "solver",
    "reference_omega",
)


class SynthesisNode(HeliNode):
    def __init__(self) -> None:
        super().__init__("synthesis_node", PARAMS)
        self.gains_pub = self.publisher(topics.GAINS)  # in the vehicle's namespace
        self.status: tuple[int, str, str, dict[str, Any]] | None = None
        self.create_service(Trigger, "~/synthesize", self._on_synthesize)
        self.create_timer(1.0, self._publish_diagnostics)
        ok, reason = self.synthesize()
        if not ok:
            self.get_logger().fatal(reason)
            time.sleep(0.5)  # let DDS deliver the ERROR diagnostic before the process ends
            raise SystemExit(1)

    def synthesize(self) -> tuple[bool, str]:
        """Solve with the current parameters; publish gains only if synthesis succeeded."""
        try:
            design = build_design(self.params)
        except ConfigError as exc:
            self.status = (2, "heli_lmi_ros: synthesis", "invalid configuration", {"reason": str(exc)})
            self._publish_diagnostics()
            return False, f"invalid configuration: {exc}"
        # The arbitrary-reference analysis SDP (seconds) feeds no diagnostic: not run at start-up.
        gains, certs = run_synthesis(design, arbitrary_references=False)
        self.status = synthesis_status(gains, certs)
        self._publish_diagnostics()
        if not gains.ok:
            return False, f"synthesis failed ({gains.status}): {gains.reason}"
        s = design.system
        self.gains_pub.publish(FACTORY.gains(gains.K, gains.L, s.input_names, s.state_names, s.tracked))
        self.get_logger().info(
            f"{gains.mode} gains published: gamma={gains.gamma:.6g}, ||T_rz||inf={certs['hinf_norm']:.6g}, "
            f"worst step-set |u|={max(certs['step_set_bound']):.4f}, {gains.solve_time_s:.2f} s"
        )
        return True, self.status[2]

    def _on_synthesize(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.synthesize()
        return response

    def _publish_diagnostics(self) -> None:
        if self.status is not None:
            self.publish_statuses([self.status])


def main(args: list[str] | None = None) -> int:
    return main_for(SynthesisNode, args)


if __name__ == "__main__":
    sys.exit(main())
