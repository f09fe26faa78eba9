"""Plant cores: the actuators in front of an airframe, the linear model stepped by exact zero-order hold.

Wind and gusts (:class:`heli_lmi_ros.runtime.disturbances.Air`) reach the linear model as air-relative velocity:
its velocity columns (u, v, w) of A are aerodynamic derivatives (at hover every one of them is: no
gravity or kinematic term sits there), so ``x_dot = A (x - E w_b) + B y``, with E placing the air velocity
in body axes ``w_b`` in the velocity states.  The air is rotated into body axes by the heading alone (the
small-angle hover attitude of the linear model), and held, like the input, over each piece of a step.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import STATE_NAMES, HeliModel

if TYPE_CHECKING:
    from heli_lmi_ros.runtime.disturbances import Air

NS = 1_000_000_000
_PSI = STATE_NAMES.index("psi")
_FLAP = np.array([STATE_NAMES.index("a"), STATE_NAMES.index("b")])


@dataclass(frozen=True)
class Pose:
    """What a plant's odometry and flapping messages carry.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The real state in the model's order (body velocities and rates, ZYX Euler attitude, flapping).
    position : ndarray, shape (3,) or None
        NED position, m (None: the origin, as a linear plant has none).
    attitude : tuple of 4 floats or None
        The attitude quaternion (x, y, z, w), body -> NED (None: from the Euler angles of ``x``).
    """

    x: np.ndarray
    position: np.ndarray | None = None
    attitude: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class OperatingPoint:
    """The trim a controller's state and commands are deviations from (the real state there, model order).

    A linear plant has none: its state is the deviation itself.
    """

    x: np.ndarray

    def deviation(self, x: np.ndarray) -> np.ndarray:
        """Return a real state (n,) as the deviation from the trim, the heading difference wrapped to [-pi, pi)."""
        dx = x - self.x
        dx[_PSI] = (dx[_PSI] + math.pi) % (2.0 * math.pi) - math.pi
        return dx

    def state(self, measured: np.ndarray) -> np.ndarray:
        """Return a measured state as the deviation from the trim, a = b = 0 (an odometry carries no flapping)."""
        dx = self.deviation(measured)
        dx[_FLAP] = 0.0
        return dx

    def flapping(self, ab: np.ndarray) -> np.ndarray:
        """Return a measured flapping (a, b) as the deviation from the trim's."""
        return ab - self.x[_FLAP]


def _step_size(dt: float) -> float:
    if not (np.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"plant step 'dt' must be > 0 s, got {dt!r}")
    return dt


class ActuatedPlant(ABC):
    """The actuator model in front of an airframe: delay line, disturbance, limits, servo states.

    A command set at time t reaches the servos ``actuator.delay`` later (a delay line on the simulated
    clock, in integer nanoseconds); each step is cut where a delayed command arrives, and a subclass
    integrates the airframe with its servos over each piece (:meth:`_advance`) under the input the servos
    see (:meth:`applied_input`).  The servos' position (+-1) and rate limits are applied to their states
    at the end of each step.

    Parameters
    ----------
    dt : float
        Integration step, s (> 0).
    m : int
        Command channels.
    disturbance_std : float
        Standard deviation of a white disturbance added to every input channel before the
        actuator limits, per unit command; 0 disables it.
    seed : int
        Seed of the disturbance generator, so runs repeat exactly.
    actuator : ActuatorModel, optional
        Servos and delay between the command and the rotor (None: ideal).
    air : Air, optional
        Wind and gusts, sampled once a step (:attr:`air_velocity`) and held over it (None: still air).
    """

    #: The trim the state is a deviation from (None: the state is the deviation itself).
    operating_point: OperatingPoint | None = None

    def __init__(
        self,
        dt: float,
        m: int,
        disturbance_std: float,
        seed: int,
        actuator: ActuatorModel | None,
        air: Air | None = None,
    ) -> None:
        self.dt = _step_size(dt)
        self.air = air
        self.air_velocity = np.zeros(3)  # NED, m/s, over the current step
        self.actuator = ActuatorModel.ideal(m) if actuator is None else actuator
        self.u = np.zeros(m)  # the newest command
        self.u_in = np.zeros(m)  # the command reaching the servos now
        self._queue: deque[tuple[int, np.ndarray]] = deque()  # (time it reaches the servos, ns; command)
        self._delay_ns = round(self.actuator.delay * NS)
        self._t_ns = 0
        self.disturbance_std = disturbance_std
        self.rng = np.random.default_rng(seed)
        ch = self.actuator.servo_channels
        # bounds of the servo states (position, rate per channel): travel +-1, rate +-limit (inf: none)
        rate = self.actuator.rate_limit[ch]
        self._servo_high = np.column_stack([np.ones(ch.size), np.where(rate > 0.0, rate, np.inf)]).ravel()
        self._servo_low = -self._servo_high

    @property
    @abstractmethod
    def x(self) -> np.ndarray:
        """Airframe state (n,), the model's order: the deviation from the operating point."""

    @property
    @abstractmethod
    def servo(self) -> np.ndarray:
        """Servo states (2 k,): position and rate of each servo channel (a view the limits act on)."""

    def pose(self) -> Pose:
        """Return what the odometry and flapping messages carry (a linear plant: its state)."""
        return Pose(self.x)

    def deviation_pose(self) -> Pose:
        """Return the pose as the deviation from the operating point, the NED position kept (the linear plant's).

        The attitude is that of the deviation's Euler angles: what a controller of the linear model reads.
        """
        pose = self.pose()
        if self.operating_point is None:
            return pose
        return Pose(self.operating_point.deviation(pose.x), pose.position)

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self._t_ns / NS

    def set_command(self, u: np.ndarray) -> bool:
        """Hold a new command (m,); a non-finite or wrong-size one is refused (returns False)."""
        u = np.asarray(u, dtype=float)
        if u.shape != self.u.shape or not np.all(np.isfinite(u)):
            return False
        self.u = u
        if self._delay_ns == 0:
            self.u_in = u
        else:
            self._queue.append((self._t_ns + self._delay_ns, u))
        return True

    def applied_input(self) -> np.ndarray:
        """Return the input the servos see: delayed command plus disturbance, clipped to the limits +-1."""
        u = self.u_in
        if self.disturbance_std > 0.0:
            u = u + self.rng.normal(0.0, self.disturbance_std, u.shape)
        return np.minimum(np.maximum(u, -1.0), 1.0)  # np.clip's values at a third of its cost on 4 entries

    @abstractmethod
    def _advance(self, h_ns: int, u: np.ndarray) -> None:
        """Integrate airframe and servos over ``h_ns`` nanoseconds with the servo input u held."""

    def step(self) -> np.ndarray:
        """Advance one step; returns the new airframe state (n,)."""
        self.advance()
        return self.x

    def advance(self) -> None:
        """Advance one step without reading the state back (:meth:`step`; a nonlinear plant's costs a pose)."""
        t, end = self._t_ns, self._t_ns + round(self.dt * NS)
        if self.air is not None:
            self.air_velocity = self.air.step(self.dt)
        while True:
            while self._queue and self._queue[0][0] <= t:
                self.u_in = self._queue.popleft()[1]
            stop = min(end, self._queue[0][0]) if self._queue else end
            self._advance(stop - t, self.applied_input())
            t = stop
            if t >= end:
                break
        self._t_ns = end
        if self._servo_high.size:  # the servos' travel and rate limits, in place (np.clip's values, cheaper)
            s = self.servo
            np.minimum(np.maximum(s, self._servo_low, out=s), self._servo_high, out=s)


class Plant(ActuatedPlant):
    """``x_dot = A x + B y``, y the servo outputs of ``sat(u + d)`` delayed (exact ZOH between input changes).

    With ideal actuators (the default) y is the held command itself, as on the design model.
    The actuators are those of :class:`ActuatedPlant`; airframe and servos are integrated together exactly.

    Parameters
    ----------
    model : HeliModel
    dt, disturbance_std, seed, actuator, air
        As :class:`ActuatedPlant`; the air enters as the module docstring says.
    """

    def __init__(
        self,
        model: HeliModel,
        dt: float,
        disturbance_std: float = 0.0,
        seed: int = 0,
        actuator: ActuatorModel | None = None,
        air: Air | None = None,
    ) -> None:
        super().__init__(_step_size(dt), model.B.shape[1], disturbance_std, seed, actuator, air)  # dt checked first
        self.model = model
        self.n = model.A.shape[0]
        self.A_p, self.B_p = self.actuator.plant(model.A, model.B)
        self.Phi, self.Gamma = zoh(self.A_p, self.B_p, dt)
        self._pieces: dict[int, tuple[np.ndarray, np.ndarray]] = {round(dt * NS): (self.Phi, self.Gamma)}
        if air is not None:  # air velocity in body axes -> x_dot: minus A's velocity columns (servo rows: none)
            names = model.state_names
            self.G_air = -self.A_p[:, [names.index(n) for n in ("u", "v", "w")]]
            self._psi = names.index("psi")
        self._air_pieces: dict[int, np.ndarray] = {}  # the ZOH of G_air, apart: the still-air steps keep their bits
        self.xs = np.zeros(self.A_p.shape[0])  # [x; servo states]

    @property
    def x(self) -> np.ndarray:
        """Airframe state (n,), the model's order."""
        return self.xs[: self.n]

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self.xs[: self.n] = value

    @property
    def servo(self) -> np.ndarray:
        """Servo states (2 k,), a view of the integrated state."""
        return self.xs[self.n :]

    def _piece(self, h_ns: int) -> tuple[np.ndarray, np.ndarray]:
        if h_ns not in self._pieces:
            self._pieces[h_ns] = zoh(self.A_p, self.B_p, h_ns / NS)
        return self._pieces[h_ns]

    def body_air(self) -> np.ndarray:
        """Return the air velocity of the current step in body axes (3,), rotated by the heading alone, m/s."""
        c, s = math.cos(self.xs[self._psi]), math.sin(self.xs[self._psi])
        n, e, d = self.air_velocity
        return np.array([c * n + s * e, c * e - s * n, d])

    def _advance(self, h_ns: int, u: np.ndarray) -> None:
        Phi, Gamma = self._piece(h_ns)
        xs = Phi @ self.xs + Gamma @ u
        if self.air is not None:
            if h_ns not in self._air_pieces:
                self._air_pieces[h_ns] = zoh(self.A_p, self.G_air, h_ns / NS)[1]
            xs += self._air_pieces[h_ns] @ self.body_air()
        self.xs = xs
