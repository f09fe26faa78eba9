"""Plant core: the linear model with its actuators, stepped by exact zero-order-hold discretisation."""

from __future__ import annotations

from collections import deque

import numpy as np

from heli_lmi_ros.actuators import ActuatorModel
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.reference import zoh

NS = 1_000_000_000


class Plant:
    """``x_dot = A x + B y``, y the servo outputs of ``sat(u + d)`` delayed (exact ZOH between input changes).

    With ideal actuators (the default) y is the held command itself, as on the design model.
    Otherwise a command set at time t reaches the servos ``actuator.delay`` later (a delay line on the
    simulated clock, in integer nanoseconds); each step is integrated exactly over the pieces between
    input changes.  The servos' position (+-1) and rate limits are applied to their states at the end
    of each step.

    Parameters
    ----------
    model : HeliModel
    dt : float
        Integration step, s (> 0).
    disturbance_std : float
        Standard deviation of a white disturbance added to every input channel before the
        actuator limits, per unit command; 0 disables it.
    seed : int
        Seed of the disturbance generator, so runs repeat exactly.
    actuator : ActuatorModel, optional
        Servos and delay between the command and the rotor (None: ideal).
    """

    def __init__(
        self,
        model: HeliModel,
        dt: float,
        disturbance_std: float = 0.0,
        seed: int = 0,
        actuator: ActuatorModel | None = None,
    ) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"plant step 'dt' must be > 0 s, got {dt!r}")
        m = model.B.shape[1]
        self.model = model
        self.dt = dt
        self.actuator = ActuatorModel.ideal(m) if actuator is None else actuator
        self.n = model.A.shape[0]
        self.A_p, self.B_p = self.actuator.plant(model.A, model.B)
        self.Phi, self.Gamma = zoh(self.A_p, self.B_p, dt)
        self._pieces: dict[int, tuple[np.ndarray, np.ndarray]] = {round(dt * NS): (self.Phi, self.Gamma)}
        self.xs = np.zeros(self.A_p.shape[0])  # [x; servo states]
        self.u = np.zeros(m)  # the newest command
        self.u_in = np.zeros(m)  # the command reaching the servos now
        self._queue: deque[tuple[int, np.ndarray]] = deque()  # (time it reaches the servos, ns; command)
        self._delay_ns = round(self.actuator.delay * NS)
        self._t_ns = 0
        self.disturbance_std = disturbance_std
        self.rng = np.random.default_rng(seed)
        ch = self.actuator.servo_channels
        self._pos = self.n + 2 * np.arange(ch.size)
        self._rate_limit = self.actuator.rate_limit[ch]

    @property
    def x(self) -> np.ndarray:
        """Airframe state (n,), the model's order."""
        return self.xs[: self.n]

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self.xs[: self.n] = value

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
        return np.clip(u, -1.0, 1.0)

    def _piece(self, h_ns: int) -> tuple[np.ndarray, np.ndarray]:
        if h_ns not in self._pieces:
            self._pieces[h_ns] = zoh(self.A_p, self.B_p, h_ns / NS)
        return self._pieces[h_ns]

    def step(self) -> np.ndarray:
        """Advance one step; returns the new airframe state (n,)."""
        t, end = self._t_ns, self._t_ns + round(self.dt * NS)
        while True:
            while self._queue and self._queue[0][0] <= t:
                self.u_in = self._queue.popleft()[1]
            stop = min(end, self._queue[0][0]) if self._queue else end
            Phi, Gamma = self._piece(stop - t)
            self.xs = Phi @ self.xs + Gamma @ self.applied_input()
            t = stop
            if t >= end:
                break
        self._t_ns = end
        if self._pos.size:  # the servos' travel and rate limits
            self.xs[self._pos] = np.clip(self.xs[self._pos], -1.0, 1.0)
            limited = self._rate_limit > 0.0
            rate = self._pos[limited] + 1
            self.xs[rate] = np.clip(self.xs[rate], -self._rate_limit[limited], self._rate_limit[limited])
        return self.x
