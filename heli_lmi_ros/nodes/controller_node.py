"""controller_node: odom, flapping (optional), reference, gains -> cmd, in the vehicle's namespace.

``control_trigger: timer`` runs the controller core on a timer at ``control_rate``;
``control_trigger: state`` runs it on each valid state arrival (the lowest latency; the state
must then come at ``control_rate``, the rate the integrators and the flapping estimator are
discretised at), the timer only sending the failsafe once the state is stale.  Before gains
arrive it publishes nothing (WARN); a state older than ``state_timeout`` (by this node's clock,
at arrival) gives the failsafe command (ERROR).  A watchdog on the steady clock does the same
when the node's own clock stops (``use_sim_time`` with a paused or dead /clock source).
In state mode both timers sleep while states come: each wakes when the last state would go
stale (``state_timeout`` after it, on its clock; the steady one a control period later, so it
stays silent while the node's clock runs) and only then ticks at ``control_rate``, so the odom
callback competes with about 2 / ``state_timeout`` timer callbacks a second instead of
2 ``control_rate``; the first failsafe goes out ``state_timeout`` after the last state (a
period later when the node's clock has stopped).
Malformed messages, and odometry in a frame of neither convention, are dropped and counted on
/diagnostics.

After the gains it also waits for a first reference for them (WARN, nothing published): the
law's heading origin is the reference heading of its first command (heli_lmi_ros.runtime.controller), so
the loop starts at trim at whatever heading the reference generator holds.

The flapping estimator runs on the gains' design model (``design_model``: the model file's or its nonlinear
model's hover linearisation), and ``trim_feedforward`` adds the trim-map feedforward of
:class:`heli_lmi_ros.runtime.law.TrimSchedule` (its map of the nonlinear model's trims, built at start-up:
0.6 s of CPU for the default bounds, ``benchmarks/bench_trim_map.py``); ``kinematic_compensation`` cancels the
rigid body's kinematic terms (:mod:`heli_lmi_ros.runtime.kinematics`).

``cmd`` is ``[lon lat col ped]``, each an offset from the model's hover trim (0 = trim, the
failsafe default) normalised to +-1 of the model's full throw about trim (``delta_cyc_max``,
``delta_col_max``, ``delta_ped_max`` of the model file); the vehicle's actuator interface adds
its own trim and scales.  Signs: +lon tilts the rotor aft, +lat right, +col more thrust, +ped
nose right.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.timer import Timer
from std_msgs.msg import Float64MultiArray

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import (
    MessageError,
    flapping_to_ab,
    gains_from_msg,
    odometry_from_cdr,
    odometry_to_state,
    vector_from_msg,
)
from heli_lmi_ros.model.actuators import from_params as actuator_from_params
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.model.trim import design_model_from_params, trim_map_from_params
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for
from heli_lmi_ros.runtime.controller import Command, Controller
from heli_lmi_ros.runtime.diagnostics import NO_REFERENCE, controller_status
from heli_lmi_ros.runtime.kinematics import kinematics_from_params
from heli_lmi_ros.runtime.watchdog import Watchdog
from heli_lmi_ros.settings import ACTUATOR_PARAMS

#: Fixed after start-up: the design model, the trim map and the loop's timing are built from them once.
READ_ONLY = (
    "model_file",
    "design_model",
    "trim_feedforward",
    "trim_map_bounds",
    "kinematic_compensation",
    "control_rate",
    "control_trigger",
    "executor",
)
PARAMS = (*READ_ONLY, "state_timeout", "flapping_timeout", "failsafe_command", *ACTUATOR_PARAMS)
NS = 1e9
FRAME_RULE = "world frame *_ned | *_enu | map | odom | earth | world, body frame *_frd | *_flu | base_link"


class ControllerNode(HeliNode):
    """The controller of the module docstring: u = K x_a + L r on cmd, failsafe on stale or bad input."""

    def __init__(self) -> None:
        super().__init__("controller_node", PARAMS, read_only=READ_ONLY)
        p = self.params
        model = design_model_from_params(p)  # the gains' design model: the flapping estimator's and the schedule's
        self.ctrl = Controller(
            model,
            1.0 / p["control_rate"],
            p["state_timeout"],
            p["flapping_timeout"],
            np.array(p["failsafe_command"]),
            actuator_from_params(p, model.B.shape[1]),
            trim_map_from_params(p),
            kinematics_from_params(p, model),
        )
        self.on_state = p["control_trigger"] == "state"
        # Everything touching the core runs in one mutually exclusive group; diagnostics beside it.
        control, report = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
        # the state path's entities without rclpy's default QoS event handlers, each a cost at every spin
        # (nodes.common.HeliNode.subscription); the low-rate inputs, reliable, keep them
        self.cmd_pub = self.publisher(topics.CMD, events=False)
        # the state as CDR bytes: rclpy would build eleven message objects and two covariance arrays per state
        # (about 65 µs) for the ten numbers the controller reads
        self.subscription(topics.ODOM, self._on_odom, control, raw=True, events=False)
        self.subscription(topics.FLAPPING, self._on_flapping, control, events=False)
        self.subscription(topics.REFERENCE, self._on_reference, control)
        self.subscription(topics.GAINS, self._on_gains, control)
        period = 1.0 / p["control_rate"]
        self.timer = self.create_timer(period, self._on_timer, callback_group=control)
        # The watchdog's timer runs on the steady clock; its times are time.monotonic_ns(), the same
        # CLOCK_MONOTONIC as rcutils' steady time, at a tenth of the cost of Clock.now().
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.watchdog = self.create_timer(period, self._on_watchdog, callback_group=control, clock=self.steady)
        # Diagnostics on the steady clock too: the status keeps coming when sim time stops.
        self.create_timer(1.0, self._publish_diagnostics, callback_group=report, clock=self.steady)
        self.rules = Watchdog.start(period, self.on_state, time.monotonic_ns())
        self.cmd_msg = FACTORY.vector_msg(np.zeros(len(INPUT_NAMES)), "cmd", INPUT_NAMES)
        self.watchdog_active = False
        self.unknown_frames: set[tuple[str, str]] = set()
        self.last_cmd = None
        self.last_status = ""
        self.reference_for: list[str] | None = None  # tracked states of the last accepted reference

    def on_parameters_changed(self, names: set[str]) -> None:
        """Apply the run-time parameters: timeouts and failsafe command."""
        p = self.params
        self.ctrl.state_timeout, self.ctrl.flapping_timeout = p["state_timeout"], p["flapping_timeout"]
        self.ctrl.failsafe = np.array(p["failsafe_command"])
        if self.on_state:  # a sleeping timer may wait for the old timeout: both re-check at once
            for timer in (self.timer, self.watchdog):
                self._wake_in(timer, self.rules.period_ns)

    def _t(self) -> float:
        return self.now_ns() / NS

    def _on_odom(self, data: bytes) -> None:
        try:
            msg = odometry_from_cdr(data)
            x, _ = odometry_to_state(msg)
        except MessageError as exc:
            self.ctrl.reject(str(exc))
            frames = (msg.header.frame_id, msg.child_frame_id) if str(exc) == "odom_unknown_frame" else None
            if frames is not None and frames not in self.unknown_frames:
                self.unknown_frames.add(frames)
                self.get_logger().error(f"odometry in unknown frames {frames} refused; known: {FRAME_RULE}")
            return
        t = self._t()
        if self.ctrl.update_state(x, t):
            self.rules.state(time.monotonic_ns())
            if self.on_state:
                self._control(t)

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
            if self.ctrl.update_reference(vector_from_msg(msg, "reference", self.ctrl.tracked)):
                self.reference_for = self.ctrl.tracked
        except MessageError as exc:
            self.ctrl.reject(str(exc))

    def _on_gains(self, msg: Float64MultiArray) -> None:
        try:
            K, L, tracked, lags = gains_from_msg(msg, INPUT_NAMES, STATE_NAMES, self.ctrl.replica_names)
        except MessageError as exc:
            self.ctrl.reject(str(exc))
            self.get_logger().error(f"gains dropped: {exc}")
            return
        if self.ctrl.set_gains(K, L, tracked, lags):
            self.get_logger().info(f"gains received for tracked states {tracked}")

    def _on_timer(self) -> None:
        t = self._t()
        # in state mode a fresh state has already produced its command; the timer covers a stale one
        age = math.inf if self.ctrl.x is None else t - self.ctrl.t_state
        send, period_ns = self.rules.on_timer(age, self.ctrl.state_timeout)
        if send:
            self._control(t)
        if period_ns is not None:
            self._wake_in(self.timer, period_ns)

    def _on_watchdog(self) -> None:
        """Steady-clock staleness: the node's clock (sim time) may have stopped with the state."""
        self.watchdog_active, period_ns = self.rules.on_watchdog(time.monotonic_ns(), self.ctrl.state_timeout)
        if self.watchdog_active:
            self._control(math.inf, regular=False)  # an infinitely old state: the core's failsafe path
        if period_ns is not None:
            self._wake_in(self.watchdog, period_ns)

    @staticmethod
    def _wake_in(timer: Timer, ns: int) -> None:
        if timer.timer_period_ns != ns:
            timer.timer_period_ns = ns
            timer.reset()  # the next call now + ns (a new period alone applies after the next call)

    def _control(self, t: float, regular: bool = True) -> None:
        if self.ctrl.has_gains and self.reference_for != self.ctrl.tracked:
            cmd = Command(None, NO_REFERENCE, np.zeros(len(INPUT_NAMES), dtype=bool))  # core not stepped
        else:
            cmd = self.ctrl.step(t)
        self.last_cmd = cmd
        if regular:
            self.rules.regular_command(time.monotonic_ns())
        if cmd.u is not None:
            self.cmd_pub.publish(FACTORY.set_data(self.cmd_msg, cmd.u))
        if cmd.status != self.last_status:  # report a change of state at once, not at the next 1 Hz tick
            self.last_status = cmd.status
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if self.last_cmd is None:
            return
        level, name, message, values = controller_status(self.ctrl, self.last_cmd)
        values["control_trigger"] = "state" if self.on_state else "timer"
        if self.watchdog_active:
            values["stale_on"] = "steady clock (the node's clock has stopped)"
        self.publish_statuses([(level, name, message, values)])


def main(args: list[str] | None = None) -> int:
    """Run the controller node; return the exit code of :func:`main_for`."""
    return main_for(ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
