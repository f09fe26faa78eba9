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

from collections.abc import Mapping
from typing import Any

import numpy as np

from heli_lmi_ros.core.frames import quaternion_to_euler
from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, HeliModel
from heli_lmi_ros.model.nonlinear import STATE_NAMES as FULL_NAMES
from heli_lmi_ros.model.nonlinear import NonlinearHeli, from_linear_state, rk4_step
from heli_lmi_ros.model.trim import Trim, load_nonlinear, trim
from heli_lmi_ros.runtime.disturbances import Air, air_from_params
from heli_lmi_ros.runtime.plant import NS, ActuatedPlant, OperatingPoint, Plant, Pose

#: The linear model's velocity, rate and flapping states: their places in the model and in the 15-state vector.
_DIRECT = ("u", "v", "q", "p", "a", "b", "w", "r")
_DIRECT_LIN = np.array([STATE_NAMES.index(n) for n in _DIRECT])
_DIRECT_FULL = np.array([FULL_NAMES.index(n) for n in _DIRECT])
_EULER = np.array([STATE_NAMES.index(n) for n in ("phi", "theta", "psi")])
_ONE = np.ones(1)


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
        s = self.state
        attitude = (float(s[7]), float(s[8]), float(s[9]), float(s[6]))  # (x, y, z, w) of the scalar-first q
        x = np.empty(self.n)
        x[_DIRECT_LIN] = s[_DIRECT_FULL]
        x[_EULER] = quaternion_to_euler(*attitude)
        return Pose(x, s[:3].copy(), attitude)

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
        """Return the map of ``[s; u; 1]`` over h to the airframe's inputs at 0, h/2, h and the servo states at h.

        Rows: ``y(c h) = C_s s(c h) + D_s u`` plus the trim's inputs for c = 0, 1/2, 1 (m each), then the servo
        bank's ZOH ``Phi s + Gamma u`` (2 k); shape (3 m + 2 k, 2 k + m + 1). One product a step.
        """
        if h_ns not in self._pieces:
            h, C, D = h_ns / NS, self._C_s, self._D_s
            Phi, Gamma = zoh(self._A_s, self._B_s, h)
            Phi_h, Gamma_h = zoh(self._A_s, self._B_s, h / 2)
            trim = self.point.inputs[:, None]
            self._pieces[h_ns] = np.block(
                [
                    [C, D, trim],
                    [C @ Phi_h, C @ Gamma_h + D, trim],
                    [C @ Phi, C @ Gamma + D, trim],
                    [Phi, Gamma, np.zeros((Phi.shape[0], 1))],
                ]
            )
        return self._pieces[h_ns]

    def _advance(self, h_ns: int, u: np.ndarray) -> None:
        out = self._servo_piece(h_ns) @ np.concatenate((self._servo, u, _ONE))
        m = u.shape[0]
        y = out[: 3 * m].tolist()
        wind = None if self.air is None else self.air_velocity
        self.state = rk4_step(self.heli, self.state, y[:m], h_ns / NS, (y[m : 2 * m], y[2 * m :]), wind)
        self._servo = out[3 * m :]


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
