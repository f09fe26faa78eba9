"""Plant core: the linear model stepped by exact zero-order-hold discretisation."""

from __future__ import annotations

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.reference import zoh


class Plant:
    """``x_dot = A x + B sat(u + d)`` held constant over each step (exact ZOH).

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
    """

    def __init__(self, model: HeliModel, dt: float, disturbance_std: float = 0.0, seed: int = 0) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"plant step 'dt' must be > 0 s, got {dt!r}")
        self.model = model
        self.dt = dt
        self.Phi, self.Gamma = zoh(model.A, model.B, dt)
        self.x = np.zeros(model.A.shape[0])
        self.u = np.zeros(model.B.shape[1])
        self.disturbance_std = disturbance_std
        self.rng = np.random.default_rng(seed)
        self.t = 0.0

    def set_command(self, u: np.ndarray) -> bool:
        """Hold a new command (m,); a non-finite or wrong-size one is refused (returns False)."""
        u = np.asarray(u, dtype=float)
        if u.shape != self.u.shape or not np.all(np.isfinite(u)):
            return False
        self.u = u
        return True

    def applied_input(self) -> np.ndarray:
        """Return the input the rotor sees: command plus disturbance, clipped to the actuator limits +-1."""
        u = self.u
        if self.disturbance_std > 0.0:
            u = u + self.rng.normal(0.0, self.disturbance_std, u.shape)
        return np.clip(u, -1.0, 1.0)

    def step(self) -> np.ndarray:
        """Advance one step; returns the new state (n,)."""
        self.x = self.Phi @ self.x + self.Gamma @ self.applied_input()
        self.t += self.dt
        return self.x
