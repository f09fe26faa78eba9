"""The nonlinear helicopter as a plant of the loop that flies: the actuators of Plant in front, fixed-step RK4.

The controller flies deviations from the hover trim of the nonlinear model (:func:`heli_lmi_ros.model.trim.trim`),
as the linear model's states and commands are: a command is an offset from the trim's inputs, and the
state :attr:`NonlinearPlant.x` the deviation from the trim's state
(the :class:`~heli_lmi_ros.runtime.plant.OperatingPoint`).
The odometry carries the real pose (:meth:`NonlinearPlant.pose`: the attitude quaternion itself, the NED
position); whoever feeds a controller from it subtracts the operating point (embedded run, replay).
plant_sim_node publishes the deviation itself instead (:meth:`ActuatedPlant.deviation_pose`), so that
controller_node, which knows only the linear model, is the same for both plants.

Wind and gusts (:class:`~heli_lmi_ros.runtime.disturbances.Air`) enter every aerodynamic load as the velocity
relative to the air (:mod:`heli_lmi_ros.model.nonlinear`), held over each step.
"""

from __future__ import annotations

import operator
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from typing import Any

import numpy as np

from heli_lmi_ros.core.frames import quaternion_to_euler
from heli_lmi_ros.core.linalg import matvec, zoh
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, HeliModel
from heli_lmi_ros.model.nonlinear import STATE_NAMES as FULL_NAMES
from heli_lmi_ros.model.nonlinear import (
    NonlinearHeli,
    batch_rk4_step,
    from_linear_state,
    rk4_step,
    to_linear_state,
)
from heli_lmi_ros.model.trim import Trim, load_nonlinear, trim
from heli_lmi_ros.runtime.disturbances import Air, air_from_params
from heli_lmi_ros.runtime.plant import NS, ActuatedPlant, OperatingPoint, Plant, Pose

#: The linear model's state from the 15 states followed by the Euler angles (phi, theta, psi): one look-up a pose.
_EULER_NAMES = ("phi", "theta", "psi")
_POSE = operator.itemgetter(
    *(len(FULL_NAMES) + _EULER_NAMES.index(n) if n in _EULER_NAMES else FULL_NAMES.index(n) for n in STATE_NAMES)
)


class NonlinearPlant(ActuatedPlant):
    """The 15-state nonlinear helicopter behind the actuators of :class:`~heli_lmi_ros.runtime.plant.ActuatedPlant`.

    The servo states advance by their exact zero-order hold (as in :class:`~heli_lmi_ros.runtime.plant.Plant`), and
    each RK4 stage of the airframe sees the servo outputs at its own time (t, t + h/2, t + h) exactly.

    Parameters
    ----------
    heli : NonlinearHeli
    point : Trim
        The operating point: the plant starts there, commands and :attr:`x` are offsets from it.
    dt, disturbance_std, seed, actuator, air
        As :class:`~heli_lmi_ros.runtime.plant.ActuatedPlant`; dt is the RK4 step.
    """

    def __init__(
        self,
        heli: NonlinearHeli,
        point: Trim,
        dt: float,
        disturbance_std: float = 0.0,
        seed: int = 0,
        actuator: ActuatorModel | None = None,
        air: Air | None = None,
    ) -> None:
        super().__init__(dt, len(INPUT_NAMES), disturbance_std, seed, actuator, air)
        self.heli, self.point = heli, point
        self.operating_point = OperatingPoint(point.x.copy())
        self.n = len(STATE_NAMES)
        self.state = point.state.copy()  # the 15 states of heli_lmi_ros.model.nonlinear
        self._A_s, self._B_s, self._C_s, self._D_s = self.actuator.servo_bank()
        self._servo = np.zeros(self._A_s.shape[0])
        self._pieces: dict[int, np.ndarray] = {}

    @property
    def servo(self) -> np.ndarray:
        """Servo states (2 k,)."""
        return self._servo

    def pose(self) -> Pose:
        """Return the real pose: body velocities and rates, flapping, ZYX Euler angles, quaternion, NED position."""
        s = self.state.tolist()  # Python floats: the same values, read cheaper than an array's entries
        attitude = (s[7], s[8], s[9], s[6])  # (x, y, z, w) of the scalar-first q
        s.extend(quaternion_to_euler(*attitude))
        return Pose(np.array(_POSE(s)), self.state[:3].copy(), attitude)

    @property
    def x(self) -> np.ndarray:
        """Deviation of the airframe state from the operating point (n,), read-only (assign the whole vector)."""
        dx = self.operating_point.deviation(self.pose().x)
        dx.setflags(write=False)
        return dx

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self.state = from_linear_state(self.point.x + np.asarray(value, dtype=float), self.state[:3])

    def _servo_piece(self, h_ns: int) -> np.ndarray:
        """Return :func:`servo_piece` of this plant's servo bank over ``h_ns`` ns (kept per length)."""
        if h_ns not in self._pieces:
            self._pieces[h_ns] = servo_piece((self._A_s, self._B_s, self._C_s, self._D_s), h_ns)
        return self._pieces[h_ns]

    def _advance(self, h_ns: int, u: np.ndarray) -> None:
        # one row [s; u; y_trim] for a plant, one per helicopter for a batch (BatchNonlinearPlant)
        out = np.concatenate((self._servo, u, self.point.inputs), axis=-1) @ self._servo_piece(h_ns).T
        self._integrate(h_ns / NS, out)

    def _integrate(self, h: float | np.ndarray, out: np.ndarray) -> None:
        """Take the RK4 step of length h (s; or one per row, (N,)) under the servo outputs ``out`` of a piece."""
        m = self.u.shape[-1]
        y0, yh, ye = out[..., :m], out[..., m : 2 * m], out[..., 2 * m : 3 * m]  # slices: a generator costs 3x
        wind = None if self.air is None else self.air_velocity
        self.state = rk4_step(self.heli, self.state, y0, h, (yh, ye), wind)
        self._servo = out[..., 3 * m :]


def servo_piece(bank: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], h_ns: int) -> np.ndarray:
    """Return the map of ``[s; u; y_trim]`` over h to the airframe's inputs at 0, h/2, h and the servo states at h.

    ``bank``: ``ActuatorModel.servo_bank()``'s ``(A_s, B_s, C_s, D_s)``. Rows: ``y(c h) = C_s s(c h) + D_s u +
    y_trim`` for c = 0, 1/2, 1 (m each; ``y_trim`` the trim's inputs), then the servo bank's ZOH ``Phi s + Gamma u``
    (2 k); shape (3 m + 2 k, 2 k + 2 m). One product a step.
    """
    A_s, B_s, C, D = bank
    h = h_ns / NS
    Phi, Gamma = zoh(A_s, B_s, h)
    Phi_h, Gamma_h = zoh(A_s, B_s, h / 2)
    eye = np.eye(D.shape[0])
    return np.block(
        [
            [C, D, eye],
            [C @ Phi_h, C @ Gamma_h + D, eye],
            [C @ Phi, C @ Gamma + D, eye],
            [Phi, Gamma, np.zeros((Phi.shape[0], D.shape[0]))],
        ]
    )


def take_arrived(queue: deque[tuple[np.ndarray, np.ndarray]], u_in: np.ndarray, t: int | np.ndarray) -> None:
    """Make each row of ``u_in`` (N, m) hold the newest command of ``queue`` that has reached its servos by t.

    ``queue``: per-row delay lines, oldest first, of (each row's arrival, ns (N,); commands (N, m)); ``t`` ns, one
    or per row. Commands that every row has taken leave the queue; ``u_in`` is written in place.
    """
    for arrival, u in queue:  # oldest first: a newer arrival overwrites an older one
        due = arrival <= t
        u_in[due] = u[due]
    while queue and (queue[0][0] <= t).all():
        queue.popleft()


def next_arrival(queue: deque[tuple[np.ndarray, np.ndarray]], t: np.ndarray, end: int) -> np.ndarray:
    """Return each row's next arrival after ``t`` (ns, (N,)) and before ``end``, ``end`` where none: a piece's end."""
    stop = np.full_like(t, end)
    for arrival, _ in queue:
        stop = np.where((arrival > t) & (arrival < stop), arrival, stop)
    return stop


class BatchNonlinearPlant(NonlinearPlant):
    """N nonlinear helicopters stepped at once: :class:`NonlinearPlant` with a sample axis first (for campaigns).

    The same delay line, servo maps, limits and RK4 (the model is vectorised; its parameters may differ per
    helicopter, see :func:`batch_heli`; each step's rotor inflows start from the step before's,
    :func:`~heli_lmi_ros.model.nonlinear.batch_rk4_step`); still air, no input disturbance.  With one actuator per
    helicopter, row i is :class:`NonlinearPlant` with its own: its own delay line on the integer-nanosecond clock,
    each step cut where its own delayed commands arrive (the other rows' pieces do not cut it), its own servo maps.

    Parameters
    ----------
    heli : NonlinearHeli
        Of :func:`batch_heli`.
    points : sequence of Trim
        Each helicopter's operating point, N.
    dt : float
        As :class:`NonlinearPlant`.
    actuator : ActuatorModel or sequence of N ActuatorModel, optional
        One for all (None: ideal), or one per helicopter; these must share their servo channels and rate limits
        (servo bandwidths, damping and delays may differ).

    Raises
    ------
    ConfigError
        Per-row actuators of different servo channels or rate limits, or not one per helicopter.
    """

    def __init__(
        self,
        heli: NonlinearHeli,
        points: Sequence[Trim],
        dt: float,
        actuator: ActuatorModel | Sequence[ActuatorModel] | None = None,
    ) -> None:
        rows = None if actuator is None or isinstance(actuator, ActuatorModel) else list(actuator)
        stacked = {f.name: np.stack([getattr(t, f.name) for t in points]) for f in fields(Trim)}
        super().__init__(heli, Trim(**stacked), dt, actuator=actuator if rows is None else rows[0])
        N, m = len(points), len(INPUT_NAMES)
        self.u, self.u_in = np.zeros((N, m)), np.zeros((N, m))
        self._servo = np.zeros((N, self._A_s.shape[0]))
        # the servo limits as whole (N, 2 k) operands: numpy's fast path, a third of a broadcast row's cost
        self._servo_low, self._servo_high = (np.tile(b, (N, 1)) for b in (self._servo_low, self._servo_high))
        self._inflow: tuple[np.ndarray, np.ndarray] | None = None  # the last step's inflows: the next one's starts
        self._rows: list[ActuatorModel] | None = rows  # None: one actuator, the single plant's delay line and maps
        if rows is None:
            return
        first = self.actuator
        if len(rows) != N or any(
            not np.array_equal(a.servo_channels, first.servo_channels)
            or not np.array_equal(a.rate_limit, first.rate_limit)
            for a in rows
        ):
            raise ConfigError(
                "BatchNonlinearPlant: one actuator per helicopter, all of the same servo channels and rate limits"
            )
        self._delay_rows = np.array([round(a.delay * NS) for a in rows], dtype=np.int64)
        self._row_queue: deque[tuple[np.ndarray, np.ndarray]] = deque()  # (each row's arrival, ns; commands)
        # one servo bank per distinct (omega, damping): the pieces are computed once per bank and length
        keys = [(a.omega.tobytes(), a.damping.tobytes()) for a in rows]
        distinct = list(dict.fromkeys(keys))
        self._bank_of = np.array([distinct.index(k) for k in keys])
        self._banks = [rows[keys.index(k)].servo_bank() for k in distinct]
        self._bank_pieces: dict[tuple[int, int], np.ndarray] = {}
        self._row_pieces: dict[bytes, np.ndarray] = {}

    @property
    def servo(self) -> np.ndarray:
        """Servo states (N, 2 k)."""
        return self._servo

    @property
    def x(self) -> np.ndarray:
        """Deviations of the airframe states from their operating points (N, n), heading wrapped to [-pi, pi)."""
        return to_linear_state(self.state, self.point.x)

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self.state = from_linear_state(self.point.x + np.asarray(value, dtype=float), self.state[:, :3])
        self._inflow = None

    def _integrate(self, h: float | np.ndarray, out: np.ndarray) -> None:
        """:meth:`NonlinearPlant._integrate` of the batch (still air), its inflows started from the step before's.

        A start far off (a row's state set anew) costs its step the cold inflow (:func:`batch_rk4_step`).
        """
        m = self.u.shape[-1]
        later = (out[:, m : 2 * m], out[:, 2 * m : 3 * m])
        self.state, self._inflow = batch_rk4_step(self.heli, self.state, out[:, :m], h, later, None, self._inflow)
        self._servo = out[:, 3 * m :]

    def set_command(self, u: np.ndarray) -> bool:
        """Hold new commands (N, m); row i's reach its servos its own delay later (per-row actuators)."""
        if self._rows is None:
            return super().set_command(u)
        u = np.asarray(u, dtype=float)
        if u.shape != self.u.shape or not np.all(np.isfinite(u)):
            return False
        self.u = u
        self._row_queue.append((self._t_ns + self._delay_rows, u.copy()))
        take_arrived(self._row_queue, self.u_in, self._t_ns)  # a row without delay holds it now
        return True

    def advance(self) -> None:
        """Advance one step: :meth:`ActuatedPlant.advance`, each row cut where its own delayed commands arrive."""
        if self._rows is None:
            return super().advance()
        end = self._t_ns + round(self.dt * NS)
        t = np.full(self.u.shape[0], self._t_ns)
        while True:
            take_arrived(self._row_queue, self.u_in, t)
            stop = next_arrival(self._row_queue, t, end)
            self._advance_rows(stop - t, self.applied_input())
            t = stop
            if (t >= end).all():
                break
        self._t_ns = end
        if self._servo_high.size:  # the servos' travel and rate limits, as ActuatedPlant.advance
            s = self.servo
            np.minimum(np.maximum(s, self._servo_low, out=s), self._servo_high, out=s)
        return None

    def _advance_rows(self, h_ns: np.ndarray, u: np.ndarray) -> None:
        """Integrate row i over ``h_ns[i]`` ns (N,) with its servo input ``u[i]`` held; a row with 0 stays put."""
        key = h_ns.tobytes()
        if key not in self._row_pieces:
            for bank, h in set(zip(self._bank_of.tolist(), h_ns.tolist(), strict=True)):
                if (bank, h) not in self._bank_pieces:
                    self._bank_pieces[bank, h] = servo_piece(self._banks[bank], h)
            self._row_pieces[key] = np.stack(
                [self._bank_pieces[b, h] for b, h in zip(self._bank_of.tolist(), h_ns.tolist(), strict=True)]
            )
        state, servo = self.state, self._servo
        self._integrate(h_ns / NS, matvec(self._row_pieces[key], np.concatenate((servo, u, self.point.inputs), 1)))
        still = h_ns == 0
        if still.any():  # already at the step's end (and kept exactly: an RK4 step of 0 could meet inf * 0)
            self.state = np.where(still[:, None], state, self.state)
            self._servo = np.where(still[:, None], servo, self._servo)


def batch_heli(helis: Sequence[NonlinearHeli]) -> NonlinearHeli:
    """Return one model whose parameters are arrays over ``helis`` (N,) where they differ (floats where not).

    The model's batch path then evaluates helicopter i on row i of a batch (its packed rows one array per
    parameter, :func:`heli_lmi_ros.model.nonlinear.f`).
    """
    first = helis[0]
    if any(
        (h.rotor, h.airframe, h.phys["rotation"]) != (first.rotor, first.airframe, first.phys["rotation"])
        for h in helis
    ):
        raise ConfigError(
            "batch_heli: the helicopters must share the rotation sense and the rotor and airframe switches"
        )

    def column(values: list[float]) -> float | np.ndarray:
        return values[0] if all(v == values[0] for v in values) else np.array(values)

    phys = {k: column([h.phys[k] for h in helis]) for k in first.phys}
    return replace(
        first,
        phys=phys,
        col_trim=column([h.col_trim for h in helis]),
        ped_trim=column([h.ped_trim for h in helis]),
    )


def hover(params: Mapping[str, Any]) -> tuple[NonlinearHeli, Trim]:
    """Return the nonlinear model of the parameters' model file and its hover trim."""
    heli = load_nonlinear(params["model_file"] or None)
    return heli, trim(heli, 0.0)


def build_plant(
    params: Mapping[str, Any], model: HeliModel, dt: float, actuator: ActuatorModel | None = None
) -> ActuatedPlant:
    """Return the plant ``plant_model`` names: the linear ``model`` or the nonlinear one of the same model file.

    Both fly in the air of the parameters (:func:`heli_lmi_ros.runtime.disturbances.air_from_params`).
    """
    air = air_from_params(params)
    if params["plant_model"] == "linear":
        return Plant(model, dt, params["disturbance_std"], params["seed"], actuator, air)
    heli, point = hover(params)
    return NonlinearPlant(heli, point, dt, params["disturbance_std"], params["seed"], actuator, air)


def operating_point(params: Mapping[str, Any]) -> OperatingPoint | None:
    """Return the operating point a controller's state is measured from (None: the linear plant's state itself)."""
    return None if params["plant_model"] == "linear" else OperatingPoint(hover(params)[1].x.copy())
