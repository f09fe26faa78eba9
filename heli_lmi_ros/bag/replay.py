"""Offline replay: re-run the controller core over a recorded bag and compare the commands.

Messages are fed in receive-time order; at equal times the causal order of one control
period applies (gains, state, reference, then the command), which is how the embedded run
and a ``ros2 bag record`` of the ROS graph both lay them down.  At every recorded
``/heli/cmd`` the core computes its own command from what it has received so far.

A bag of the embedded run replays exactly (difference 0).  A bag of the ROS graph replays up to
the executor's timing: a message that arrived between the controller's computation and the
recorder's reception of the command is seen one period early, so use a looser tolerance.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import (
    MessageError,
    flapping_to_ab,
    gains_from_msg,
    odometry_to_state,
    vector_from_msg,
)
from heli_lmi_ros.bag.recording import BagError, read_bag
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, HeliModel
from heli_lmi_ros.model.trim import TrimMap
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.kinematics import KinematicCompensation
from heli_lmi_ros.runtime.plant import OperatingPoint

REQUIRED = (topics.GAINS.name, topics.ODOM.name, topics.REFERENCE.name, topics.CMD.name)
_ORDER = {
    topics.GAINS.name: 0,
    topics.ODOM.name: 1,
    topics.FLAPPING.name: 1,
    topics.REFERENCE.name: 2,
    topics.CMD.name: 3,
}
NS = 1_000_000_000


@dataclass(frozen=True)
class ReplayReport:
    """Outcome of a replay.

    Attributes
    ----------
    commands : int
        Recorded commands compared with a recomputed one.
    max_abs_diff : float
        Largest ``|u_recorded - u_recomputed|`` over all compared commands and channels.
    worst_time_s : float
        Receive time of that command, s.
    not_compared : dict[str, int]
        Recorded commands that could not be compared, by reason: ``no_gains`` (recorded before
        the first gains), a message fault of the recorded command (e.g. ``cmd_non_finite``), or
        ``recomputed_non_finite``.
    rejected : dict[str, int]
        Inputs the core dropped, by reason.
    """

    commands: int
    max_abs_diff: float
    worst_time_s: float
    not_compared: dict[str, int]
    rejected: dict[str, int]

    @property
    def skipped(self) -> int:
        """Recorded commands not compared."""
        return sum(self.not_compared.values())

    def passes(self, tolerance: float) -> bool:
        """Every recorded command was compared and none differs by more than ``tolerance``."""
        return self.skipped == 0 and self.max_abs_diff <= tolerance


def replay(
    bag: str | Path,
    model: HeliModel,
    control_rate: float,
    state_timeout: float,
    flapping_timeout: float,
    failsafe: np.ndarray,
    namespace: str = topics.DEFAULT_NAMESPACE,
    actuator: ActuatorModel | None = None,
    point: OperatingPoint | None = None,
    trim_map: TrimMap | None = None,
    kinematics: KinematicCompensation | None = None,
) -> ReplayReport:
    """Replay ``bag`` through a fresh :class:`~heli_lmi_ros.runtime.controller.Controller`.

    The topics read are vehicle ``namespace``'s.
    ``actuator`` is the loop's actuator model, for gains that weigh its servo and delay states; ``point`` the
    operating point the controller's state is measured from (a nonlinear plant's trim; None: the odometry's state);
    ``trim_map`` the controller's trim-map feedforward and ``kinematics`` its kinematic compensation (None: off).

    Raises
    ------
    BagError
        The bag is unreadable, lacks a required topic or has no gains to replay.
    """
    # Read the vehicle's topics under their default-namespace names.
    names = {
        t.name_in(namespace): t.name for t in (topics.GAINS, topics.ODOM, topics.FLAPPING, topics.REFERENCE, topics.CMD)
    }
    inv = {default: actual for actual, default in names.items()}
    data = read_bag(bag, [inv[n] for n in REQUIRED], optional=[inv[topics.FLAPPING.name]])
    data = {names[topic]: msgs for topic, msgs in data.items()}
    events = sorted(
        ((t, _ORDER[topic], k, topic, msg) for topic, msgs in data.items() for k, (t, msg) in enumerate(msgs)),
        key=lambda e: e[:3],
    )
    ctrl = Controller(
        model, 1.0 / control_rate, state_timeout, flapping_timeout, failsafe, actuator, trim_map, kinematics
    )
    worst, worst_t, compared = 0.0, 0.0, 0
    not_compared: Counter[str] = Counter()
    for t_ns, _, _, topic, msg in events:
        try:
            if topic == topics.GAINS.name:
                ctrl.set_gains(*gains_from_msg(msg, INPUT_NAMES, STATE_NAMES, ctrl.replica_names))
            elif topic == topics.ODOM.name:
                x, _ = odometry_to_state(msg)
                # arrival time, as the controller node measures staleness
                ctrl.update_state(x if point is None else point.state(x), t_ns / NS)
            elif topic == topics.FLAPPING.name:
                ab, _ = flapping_to_ab(msg)
                ctrl.update_flapping(ab if point is None else point.flapping(ab), t_ns / NS)
            elif topic == topics.REFERENCE.name:
                if not ctrl.has_gains:
                    continue  # as the controller node: the layout is checked against the gains
                ctrl.update_reference(vector_from_msg(msg, "reference", ctrl.tracked))
        except MessageError as exc:
            ctrl.reject(str(exc))
        if topic != topics.CMD.name:
            continue
        # The recorded command was computed and sent whatever it holds: step first (the integrators advance), then
        # compare; a command that cannot be compared is counted, and fails the verdict.
        cmd = ctrl.step(t_ns / NS)
        try:
            recorded = vector_from_msg(msg, "cmd", INPUT_NAMES)
        except MessageError as exc:
            not_compared[str(exc)] += 1
            continue
        if cmd.u is None:
            not_compared["no_gains"] += 1
            continue
        if not np.all(np.isfinite(cmd.u)):
            not_compared["recomputed_non_finite"] += 1
            continue
        diff = float(np.abs(cmd.u - recorded).max())
        compared += 1
        if diff > worst:
            worst, worst_t = diff, t_ns / NS
    if compared == 0:
        raise BagError(f"{bag}: no command could be recomputed (no valid /heli/gains before the commands)")
    return ReplayReport(compared, worst, worst_t, dict(not_compared), dict(ctrl.counters.rejected))
