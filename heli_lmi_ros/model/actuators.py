"""The actuators of the loop that flies: servos, transport delay, computation delay, rate limits.

One description, read by the design, every certificate and every plant.  Each command channel goes

    command u_k (held by the controller, +-1)  ->  delay tau  ->  servo  ->  swashplate / tail pitch y

where the servo is second order, ``y'' = w_n^2 (u_in - y) - 2 zeta w_n y'`` (Gavrilets, Mettler & Feron,
AIAA 2001-4333: swashplate w_n = 36 rad/s, zeta = 0.5; tail w_n = 44 rad/s, zeta = 0.6), and
``tau = actuator_delay + computation_delay``.  A channel with ``w_n = 0`` has no servo (y = u_in); with
every channel so and both delays zero the loop is the ideal one (y = u_k), and everything reduces to it.

The computation delay is the implementation's: a timer-triggered controller reads the newest state and
its command goes out at the next tick, one control period later in the worst case; a state-triggered one
answers each state within its measured latency (p99 about 2.5 ms on the reference machine).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_lmi_ros.errors import ConfigError

#: Computation delay of the state trigger when ``computation_delay`` is negative (automatic), s.
STATE_TRIGGER_DELAY = 0.0025


@dataclass(frozen=True)
class ActuatorModel:
    """Servo bank and delays of the flying loop.

    Attributes
    ----------
    omega : ndarray, shape (m,)
        Servo natural frequencies, rad/s; 0 = no servo on that channel.
    damping : ndarray, shape (m,)
        Servo damping ratios.
    actuator_delay : float
        Transport delay between the controller's output and the servos, s.
    computation_delay : float
        Delay of the controller's own implementation (resolved, not automatic), s.
    rate_limit : ndarray, shape (m,)
        Servo rate limits, normalised command per second; 0 = none.  Nonlinear: the plants apply it, the
        certificates check that the linear loop's servo rate stays below it.
    """

    omega: np.ndarray
    damping: np.ndarray
    actuator_delay: float = 0.0
    computation_delay: float = 0.0
    rate_limit: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = np.size(self.omega)
        rate = np.zeros(m) if self.rate_limit is None else np.asarray(self.rate_limit, dtype=float)
        object.__setattr__(self, "omega", np.asarray(self.omega, dtype=float).reshape(m))
        object.__setattr__(self, "damping", np.asarray(self.damping, dtype=float).reshape(m))
        object.__setattr__(self, "rate_limit", np.broadcast_to(rate, (m,)).copy())
        for name, v, lo in (("servo_omega", self.omega, 0.0), ("servo_rate_limit", self.rate_limit, 0.0)):
            if not (np.all(np.isfinite(v)) and np.all(v >= lo)):
                raise ConfigError(f"'{name}' must be finite and >= {lo}, got {v.tolist()}")
        if not (np.all(np.isfinite(self.damping)) and np.all(self.damping > 0.0)):
            raise ConfigError(f"'servo_damping' must be finite and > 0, got {self.damping.tolist()}")
        for name in ("actuator_delay", "computation_delay"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"'{name}' must be a finite number >= 0 s, got {v!r}")

    @classmethod
    def ideal(cls, m: int) -> ActuatorModel:
        """No servos, no delay: the loop of the design model itself."""
        return cls(np.zeros(m), np.ones(m))

    @property
    def m(self) -> int:
        """Number of command channels."""
        return self.omega.size

    @property
    def delay(self) -> float:
        """Total delay from the state a command is computed from to the servo input, s."""
        return self.actuator_delay + self.computation_delay

    @property
    def servo_channels(self) -> np.ndarray:
        """Indices of the channels with a servo."""
        return np.flatnonzero(self.omega > 0.0)

    @property
    def is_ideal(self) -> bool:
        """No servo and no delay: y = u_k."""
        return self.servo_channels.size == 0 and self.delay == 0.0

    def servo_state_names(self, input_names: tuple[str, ...]) -> tuple[str, ...]:
        """Names of the servo states, two per servo channel (position, rate)."""
        return tuple(f"servo_{input_names[i]}{s}" for i in self.servo_channels for s in ("", "_rate"))

    def servo_bank(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous state space of the servos, ``s' = A_s s + B_s u_in``, ``y = C_s s + D_s u_in``.

        Returns
        -------
        A_s : ndarray, shape (2 k, 2 k)
            k servo channels, states (position, rate) each.
        B_s : ndarray, shape (2 k, m)
        C_s : ndarray, shape (m, 2 k)
        D_s : ndarray, shape (m, m)
            Identity on the channels without a servo.
        """
        ch = self.servo_channels
        k, m = ch.size, self.m
        A_s, B_s = np.zeros((2 * k, 2 * k)), np.zeros((2 * k, m))
        C_s, D_s = np.zeros((m, 2 * k)), np.diag((self.omega == 0.0).astype(float))
        for j, i in enumerate(ch):
            w, z = self.omega[i], self.damping[i]
            A_s[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = [[0.0, 1.0], [-w * w, -2.0 * z * w]]
            B_s[2 * j + 1, i] = w * w
            C_s[i, 2 * j] = 1.0
        return A_s, B_s, C_s, D_s

    def plant(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Put the airframe ``x' = A x + B y`` in series with the servos: state ``[x; s]``, input u_in.

        A (..., n, n) and B (..., n, m) may be stacks of airframes (the result then has their leading axes).

        Returns
        -------
        A_p : ndarray, shape (..., n + 2 k, n + 2 k)
        B_p : ndarray, shape (..., n + 2 k, m)
        """
        A_s, B_s, C_s, D_s = self.servo_bank()
        *stack, n, m = B.shape
        k2 = A_s.shape[0]
        A_p, B_p = np.zeros((*stack, n + k2, n + k2)), np.zeros((*stack, n + k2, m))
        A_p[..., :n, :n], A_p[..., :n, n:], A_p[..., n:, n:] = A, B @ C_s, A_s
        B_p[..., :n, :], B_p[..., n:, :] = B @ D_s, B_s
        return A_p, B_p

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (every field, the resolved delays included)."""
        return {
            "servo_omega": self.omega.tolist(),
            "servo_damping": self.damping.tolist(),
            "servo_rate_limit": self.rate_limit.tolist(),
            "actuator_delay": self.actuator_delay,
            "computation_delay": self.computation_delay,
        }

    def digest(self) -> str:
        """SHA-256 of :meth:`describe` as canonical JSON: names the actuator model a gains file was made for."""
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()


#: The parameters of the ideal loop: no servos, no delay (the continuous design of eq. 2-5, as the paper's).
IDEAL_PARAMS: dict[str, Any] = {"servo_omega": [0.0], "actuator_delay": 0.0, "computation_delay": 0.0}


def computation_delay(p: Mapping[str, Any]) -> float:
    """Return the computation delay in force: ``computation_delay`` if >= 0, else the trigger's own, s."""
    if p["computation_delay"] >= 0.0:
        return float(p["computation_delay"])
    return 1.0 / p["control_rate"] if p["control_trigger"] == "timer" else STATE_TRIGGER_DELAY


def from_params(p: Mapping[str, Any], m: int, with_computation: bool = True) -> ActuatorModel:
    """Build the actuator model of validated parameters, for m command channels.

    ``with_computation`` False leaves the computation delay out: a plant on a real ROS graph gets the
    controller's real one from the graph itself.
    """

    def per_channel(name: str) -> np.ndarray:
        v = np.asarray(p[name], dtype=float)
        if v.size not in (1, m):
            raise ConfigError(f"'{name}' must have 1 or {m} entries (one per input), got {v.size}")
        return np.broadcast_to(v, (m,)).copy()

    return ActuatorModel(
        omega=per_channel("servo_omega"),
        damping=per_channel("servo_damping"),
        actuator_delay=float(p["actuator_delay"]),
        computation_delay=computation_delay(p) if with_computation else 0.0,
        rate_limit=per_channel("servo_rate_limit"),
    )
