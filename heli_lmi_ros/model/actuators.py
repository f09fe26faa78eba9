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
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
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


@dataclass(frozen=True)
class ActuatorUncertainty:
    """The actuator's uncertain groups: one servo-bandwidth factor and the transport delay's range.

    Attributes
    ----------
    omega_delta : float
        Relative bound delta in [0, 1): every servo's omega times one factor ``s in [1 - delta, 1 + delta]``
        (0: exact).
    delay_range : tuple of 2 floats or None
        ``(lo, hi)``, s, the range of ``actuator_delay`` (None: exact).
    """

    omega_delta: float = 0.0
    delay_range: tuple[float, float] | None = None

    @property
    def count(self) -> int:
        """Number of uncertain actuator groups (0, 1 or 2): each doubles the set's vertex count."""
        return int(self.omega_delta > 0.0) + int(self.delay_range is not None)

    def axes(self) -> list[tuple[str, float, float]]:
        """Return ``(name, lo, hi)`` of each uncertain group: servo factor (1), transport delay (s)."""
        out = []
        if self.omega_delta > 0.0:
            out.append(("servo_omega_factor", 1.0 - self.omega_delta, 1.0 + self.omega_delta))
        if self.delay_range is not None:
            out.append(("actuator_delay", *self.delay_range))
        return out

    def at(self, nominal: ActuatorModel, values: Sequence[float]) -> ActuatorModel:
        """Return ``nominal`` with the groups of :meth:`axes` at ``values`` (one per group, in that order)."""
        named = dict(zip((a[0] for a in self.axes()), values, strict=True))
        return replace(
            nominal,
            omega=nominal.omega * named.get("servo_omega_factor", 1.0),
            actuator_delay=float(named.get("actuator_delay", nominal.actuator_delay)),
        )

    def corners(self, nominal: ActuatorModel) -> list[tuple[str, ActuatorModel]]:
        """Return the ``2^count`` corner actuators with their labels (empty when exact)."""
        axes = self.axes()
        if not axes:
            return []
        out = []
        for corner in itertools.product(*[(lo, hi) for _, lo, hi in axes]):
            label = ",".join(f"{name}={v:g}" for (name, _, _), v in zip(axes, corner, strict=True))
            out.append((label, self.at(nominal, corner)))
        return out

    def draw(self, rng: np.random.Generator, nominal: ActuatorModel) -> ActuatorModel:
        """Draw one actuator from ``rng``: each group uniform on its range, in the order of :meth:`axes`."""
        axes = self.axes()
        if not axes:
            return nominal
        return self.at(nominal, rng.uniform([lo for _, lo, _ in axes], [hi for _, _, hi in axes]))

    def describe(self) -> dict[str, Any]:
        """JSON-ready description: each uncertain group's range (empty when exact)."""
        return {name: [lo, hi] for name, lo, hi in self.axes()}


#: The exact actuator: no uncertain group.
EXACT = ActuatorUncertainty()


def uncertainty_from_params(p: Mapping[str, Any]) -> ActuatorUncertainty:
    """Build the actuator groups of ``uncertainty_servo_omega`` and ``uncertainty_actuator_delay``.

    Raises
    ------
    ConfigError
        A bound outside [0, 1) (or one on a loop without servos), a delay range that is not ``[0.0, 0.0]``
        (exact) and does not contain ``actuator_delay`` with ``lo < hi``.
    """
    delta = p["uncertainty_servo_omega"]
    if not (math.isfinite(delta) and 0.0 <= delta < 1.0):
        raise ConfigError(
            f"'uncertainty_servo_omega' must be a relative bound in [0, 1) (1 or more stops or flips a servo), "
            f"got {delta!r}"
        )
    if delta > 0.0 and not any(w > 0.0 for w in p["servo_omega"]):
        raise ConfigError("'uncertainty_servo_omega' must be 0 without servos (every 'servo_omega' is 0)")
    lo, hi = p["uncertainty_actuator_delay"]
    if lo == hi == 0.0:
        return ActuatorUncertainty(float(delta))
    d = p["actuator_delay"]
    if not (0.0 <= lo <= d <= hi and lo < hi):
        raise ConfigError(
            f"'uncertainty_actuator_delay' must be [0.0, 0.0] (exact) or a range [lo, hi] in s with "
            f"0 <= lo <= actuator_delay ({d:g}) <= hi and lo < hi, got {[lo, hi]}"
        )
    return ActuatorUncertainty(float(delta), (float(lo), float(hi)))
