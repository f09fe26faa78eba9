"""What each component reports on /diagnostics, as ``(level, name, message, values)`` tuples.

Levels follow diagnostic_msgs/msg/DiagnosticStatus (0 OK, 1 WARN, 2 ERROR, 3 STALE).  The
meanings are listed in the README's diagnostics table.
"""

from __future__ import annotations

from typing import Any

from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.runtime.controller import FAILSAFE_STATUSES, NO_GAINS, Command, Controller

#: Diagnostic levels (diagnostic_msgs/msg/DiagnosticStatus).
OK, WARN, ERROR, STALE = 0, 1, 2, 3

Status = tuple[int, str, str, dict[str, Any]]

#: controller_node's status while it has gains but no reference for them yet (it publishes nothing).
NO_REFERENCE = "no_reference"

SYNTHESIS = "heli_lmi_ros: synthesis"
CONTROLLER = "heli_lmi_ros: controller"
PLANT = "heli_lmi_ros: plant_sim"
REFERENCE = "heli_lmi_ros: reference"


def synthesis_status(
    gains: SynthesisResult, certificates: dict[str, Any] | None, previous_kept: bool = False
) -> Status:
    """OK when the gains were published; ERROR when there are none; WARN when previous gains are kept.

    ``previous_kept``: an earlier synthesis's gains are still in use (a failed re-synthesis).
    Paper-mode gains are published with WARN when a paper claim failed (``gains.reason``).
    """
    values: dict[str, Any] = {
        "mode": gains.mode,
        "status": gains.status,
        "solver": gains.solver,
        "solve_time_s": f"{gains.solve_time_s:.3f}",
    }
    if gains.reason:
        values["reason"] = gains.reason
    if certificates:
        values.update({k: repr(v["passed"]) for k, v in certificates.get("checks", {}).items()})
        values["hinf_norm"] = repr(certificates["hinf_norm"])
        values["step_set_bound"] = repr([round(v, 6) for v in certificates["step_set_bound"]])
        vc = certificates.get("vertex_certificates")
        if vc:  # robust design: every check at its worst vertex
            values["vertices"] = len(vc["vertices"])
            values.update(
                {
                    f"vertex_{k}": f"{v['passed']} ({v['value']:.6g} vs {v['limit']:.6g} at {v['vertex']})"
                    for k, v in vc["checks"].items()
                }
            )
    if not gains.ok:
        if previous_kept:
            return WARN, SYNTHESIS, f"re-synthesis failed, previous gains kept: {gains.reason}", values
        return ERROR, SYNTHESIS, f"synthesis {gains.status}, no gains published: {gains.reason}", values
    values.update(gamma=repr(gains.gamma), tau1=repr(gains.tau1), tau2=repr(gains.tau2))
    if gains.reason:
        return WARN, SYNTHESIS, f"{gains.mode} gains published, gamma={gains.gamma:.4g}; {gains.reason}", values
    return OK, SYNTHESIS, f"{gains.status} gains published, gamma={gains.gamma:.4g}", values


def controller_status(ctrl: Controller, cmd: Command) -> Status:
    """WARN without gains or reference, or on saturation; ERROR on a failsafe command (stale/no state, overflow)."""
    c = ctrl.counters
    values: dict[str, Any] = {
        "status": cmd.status,
        "commands": c.commands,
        "failsafe_commands": c.failsafe_commands,
        "non_finite_commands": c.non_finite_commands,
        "saturated_commands": c.saturated_commands,
        "saturated_per_channel": list(map(int, c.saturated_per_channel)),
        "peak_abs_raw_command": [round(float(v), 6) for v in c.peak_abs_raw],
        "flapping_estimated": cmd.flapping_estimated,
        "rejected_total": sum(c.rejected.values()),
    }
    values.update({f"rejected_{k}": v for k, v in sorted(c.rejected.items())})
    if cmd.status == NO_GAINS:
        return WARN, CONTROLLER, "waiting for gains on /heli/gains; publishing nothing", values
    if cmd.status == NO_REFERENCE:
        return WARN, CONTROLLER, "gains in, waiting for a reference on the reference topic; publishing nothing", values
    if cmd.status in FAILSAFE_STATUSES:
        return ERROR, CONTROLLER, f"{cmd.status}: failsafe command {ctrl.failsafe.tolist()}", values
    if cmd.saturated.any():
        return WARN, CONTROLLER, "command saturated (clipped to +-1)", values
    if c.rejected:
        return WARN, CONTROLLER, f"running; {sum(c.rejected.values())} input message(s) dropped", values
    return OK, CONTROLLER, "running", values
