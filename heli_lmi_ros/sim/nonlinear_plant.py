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
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from typing import Any

import numpy as np

from heli_lmi_ros.core.frames import quaternion_to_euler
from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, HeliModel
from heli_lmi_ros.model.nonlinear import STATE_NAMES as FULL_NAMES
from heli_lmi_ros.model.nonlinear import NonlinearHeli, from_linear_state, rk4_step, to_linear_state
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
        """Return the map of ``[s; u; y_trim]`` over h to the airframe's inputs at 0, h/2, h and the servo states at h.

        Rows: ``y(c h) = C_s s(c h) + D_s u + y_trim`` for c = 0, 1/2, 1 (m each; ``y_trim`` the trim's inputs),
        then the servo bank's ZOH ``Phi s + Gamma u`` (2 k); shape (3 m + 2 k, 2 k + 2 m). One product a step.
        """
        if h_ns not in self._pieces:
            h, C, D = h_ns / NS, self._C_s, self._D_s
            Phi, Gamma = zoh(self._A_s, self._B_s, h)
            Phi_h, Gamma_h = zoh(self._A_s, self._B_s, h / 2)
            eye = np.eye(D.shape[0])
            self._pieces[h_ns] = np.block(
                [
                    [C, D, eye],
                    [C @ Phi_h, C @ Gamma_h + D, eye],
                    [C @ Phi, C @ Gamma + D, eye],
                    [Phi, Gamma, np.zeros((Phi.shape[0], D.shape[0]))],
                ]
            )
        return self._pieces[h_ns]

    def _advance(self, h_ns: int, u: np.ndarray) -> None:
        # one row [s; u; y_trim] for a plant, one per helicopter for a batch (BatchNonlinearPlant)
        out = np.concatenate((self._servo, u, self.point.inputs), axis=-1) @ self._servo_piece(h_ns).T
        m = u.shape[-1]
        y0, yh, ye = out[..., :m], out[..., m : 2 * m], out[..., 2 * m : 3 * m]  # slices: a generator costs 3x
        wind = None if self.air is None else self.air_velocity
        self.state = rk4_step(self.heli, self.state, y0, h_ns / NS, (yh, ye), wind)
        self._servo = out[..., 3 * m :]


class BatchNonlinearPlant(NonlinearPlant):
    """N nonlinear helicopters stepped at once: :class:`NonlinearPlant` with a sample axis first (for campaigns).

    The same delay line, servo maps, limits and RK4 (the model is vectorised; its parameters may differ per
    helicopter, see :func:`batch_heli`); still air, no input disturbance.

    Parameters
    ----------
    heli : NonlinearHeli
        Of :func:`batch_heli`.
    points : sequence of Trim
        Each helicopter's operating point, N.
    dt, actuator
        As :class:`NonlinearPlant`.
    """

    def __init__(
        self, heli: NonlinearHeli, points: Sequence[Trim], dt: float, actuator: ActuatorModel | None = None
    ) -> None:
        stacked = {f.name: np.stack([getattr(t, f.name) for t in points]) for f in fields(Trim)}
        super().__init__(heli, Trim(**stacked), dt, actuator=actuator)
        N, m = len(points), len(INPUT_NAMES)
        self.u, self.u_in = np.zeros((N, m)), np.zeros((N, m))
        self._servo = np.zeros((N, self._A_s.shape[0]))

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


def batch_heli(helis: Sequence[NonlinearHeli]) -> NonlinearHeli:
    """Return one model whose parameters are arrays over ``helis`` (N,) where they differ (floats where not).

    The model's one code path then evaluates helicopter i on row i of a batch (numpy broadcasting).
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
