"""plant_sim_node: integrates the airframe at ``sim_rate``; cmd in, odom + flapping out (vehicle namespace).

``plant_model`` picks the airframe: the model file's linear model, or the nonlinear 6-DOF helicopter of its
``physical:`` section about its hover trim (:mod:`heli_lmi_ros.sim.nonlinear_plant`, RK4 at ``sim_rate``, pose
included).  Either publishes the linear model's convention: the state as the deviation from the operating
point (the nonlinear plant subtracts its trim itself, attitude and flapping included; the position is the
real one), so controller_node, which knows only the linear model, flies both unchanged.  Both fly in the
parameters' wind and turbulence, and the odometry carries their sensor noise and bias
(:mod:`heli_lmi_ros.runtime.disturbances`).

On the wall clock it keeps real time: a tick makes every step due by the node's clock (a late one
several, published once), since the controller and reference run on that clock too; one step a
tick, on a loaded machine (a 500 Hz rclpy timer ticking at 180 Hz), flew the controller against
a vehicle in slow motion (0.36 x real time, commands 2.6 x the certified step-set peak).

``odom_rate`` (0: every step) publishes odometry and flapping every ``sim_rate / odom_rate`` steps, as a
sensor (an EKF) publishes at its own rate: a tick publishes the newest such step it made, stamped with
its time, or nothing.  ``control_rate`` is declared to refuse an ``odom_rate`` it does not divide.

``odom_frame_convention`` picks the axes of the published odometry and flapping: the model's
NED/FRD (``odom_ned``/``base_link_frd``) or REP-103 ENU/FLU (``odom``/``base_link``).

With ``publish_clock`` it owns simulated time: each step advances it by 1/sim_rate and publishes
/clock, so the other nodes run on it with ``use_sim_time``.  ``~/set_paused`` (std_srvs/SetBool)
stops and resumes the plant (publishing stops too: how the controller's failsafe is exercised).
``initial_heading`` starts the vehicle at another heading than north (the dynamics do not depend
on it; the odometry's quaternion carries it, wrapped to (-pi, pi]).
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import replace

from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MessageError, vector_from_msg
from heli_lmi_ros.model.actuators import from_params as actuator_from_params
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, load_model
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for
from heli_lmi_ros.runtime.diagnostics import OK, PLANT, WARN
from heli_lmi_ros.runtime.disturbances import PARAMS as DISTURBANCE_PARAMS
from heli_lmi_ros.runtime.disturbances import sensor_from_params
from heli_lmi_ros.runtime.plant import Pose
from heli_lmi_ros.settings import odom_every
from heli_lmi_ros.sim.nonlinear_plant import build_plant

PARAMS = (
    "model_file",
    "sim_rate",
    "odom_rate",
    "control_rate",
    "plant_model",
    "disturbance_std",
    "seed",
    *DISTURBANCE_PARAMS,
    "publish_clock",
    "odom_frame_convention",
    "initial_heading",
    "servo_omega",
    "servo_damping",
    "servo_rate_limit",
    "actuator_delay",
)


class PlantSimNode(HeliNode):
    """The simulated plant of the module docstring."""

    def __init__(self) -> None:
        super().__init__("plant_sim_node", PARAMS, read_only=PARAMS)
        p = self.params
        model = load_model(p["model_file"] or None)
        # the controller's computation delay is the graph's own here, not modelled a second time
        actuator = actuator_from_params(p, model.B.shape[1], with_computation=False)
        self.plant = build_plant(p, model, 1.0 / p["sim_rate"], actuator)
        self.sensor = sensor_from_params(p)
        self.flap_idx = [STATE_NAMES.index(s) for s in ("a", "b")]
        x = self.plant.x.copy()
        x[STATE_NAMES.index("psi")] = p["initial_heading"]  # heading-invariant dynamics
        self.plant.x = x
        self.paused = False
        self.rejected: Counter = Counter()
        self.sim_ns = 0
        self.step_ns = round(1e9 * self.plant.dt)
        self.steps = 0  # made since the start
        self.odom_every = odom_every(p)
        self.next_ns: int | None = None  # wall clock: when the next step is due (None: at the next tick)
        self.catch_up_steps = 0  # steps beyond one a tick, made because the tick came late
        self.convention = p["odom_frame_convention"]
        self.odom_pub = self.publisher(topics.ODOM)
        self.flap_pub = self.publisher(topics.FLAPPING)
        self.clock_pub = self.publisher(topics.CLOCK) if p["publish_clock"] else None
        self.subscription(topics.CMD, self._on_cmd)
        self.create_service(SetBool, "~/set_paused", self._on_pause)
        self.create_timer(1.0 / p["sim_rate"], self._on_timer)
        self.create_timer(1.0, self._publish_diagnostics)

    def _on_cmd(self, msg: Float64MultiArray) -> None:
        try:
            u = vector_from_msg(msg, "cmd", INPUT_NAMES)
        except MessageError as exc:
            self.rejected[str(exc)] += 1
            return
        self.plant.set_command(u)

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.paused = bool(request.data)
        self.next_ns = None  # the paused time is not made up for
        response.success, response.message = True, "paused" if self.paused else "running"
        return response

    def _on_timer(self) -> None:
        if self.paused:
            return
        if self.clock_pub is not None:  # it owns time: one step a tick
            self.sim_ns += self.step_ns
            due = self._advance(1, self.sim_ns)
            self.clock_pub.publish(FACTORY.clock(self.sim_ns))
        else:
            now = self.now_ns()
            if self.next_ns is None:
                self.next_ns = now
            if self.next_ns > now:  # the timer ran ahead of the clock by its jitter: nothing new to publish
                return
            steps = (now - self.next_ns) // self.step_ns + 1  # every step due by now
            due = self._advance(steps, self.next_ns)
            self.next_ns += steps * self.step_ns
            self.catch_up_steps += steps - 1
        if due is None:  # no odometry step in this tick
            return
        pose, t_ns = due
        sensed = pose if self.sensor is None else self.sensor.measure(pose)
        self.odom_pub.publish(
            FACTORY.odometry(sensed.x, t_ns, sensed.position, convention=self.convention, attitude=sensed.attitude)
        )
        self.flap_pub.publish(FACTORY.flapping(pose.x[self.flap_idx], t_ns, convention=self.convention))

    def _advance(self, steps: int, t_ns: int) -> tuple[Pose, int] | None:
        """Make ``steps`` plant steps, the first due at ``t_ns`` (ns); return the tick's newest odometry step.

        That step's pose and the time it is of (the time its step was due), or None when the tick made none;
        the pose is read at that step only.
        """
        newest = (self.steps + steps) // self.odom_every * self.odom_every  # its count of steps since the start
        due = None
        for k in range(steps):
            self.plant.step()
            self.steps += 1
            if self.steps == newest:
                pose = self.plant.deviation_pose()
                due = (replace(pose, x=pose.x.copy()), t_ns + k * self.step_ns)  # a copy: later steps move the plant
        return due

    def _publish_diagnostics(self) -> None:
        level = WARN if self.rejected or self.paused else OK
        message = "paused" if self.paused else ("running; commands dropped" if self.rejected else "running")
        values = {
            "sim_time_s": f"{self.plant.t:.3f}",
            "plant_model": self.params["plant_model"],
            "command": self.plant.u.tolist(),
            "odom_frame_convention": self.convention,
            "catch_up_steps": self.catch_up_steps,
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
        }
        self.publish_statuses([(level, PLANT, message, values)])


def main(args: list[str] | None = None) -> int:
    """Run the plant simulation node; return the exit code of :func:`main_for`."""
    return main_for(PlantSimNode, args)


if __name__ == "__main__":
    sys.exit(main())
