"""Critically damped second-order reference models (paper Fig. 2) and step scenarios.

Each channel shapes a step target ``c_j`` into ``r_j`` by

    r_j'' = omega_j^2 (c_j - r_j) - 2 omega_j r_j'

whose step response ``1 - (1 + omega t) e^{-omega t}`` has no overshoot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from heli_lmi_ros.core.linalg import zoh
from heli_lmi_ros.errors import ConfigError


def omega_vector(omega: float | Sequence[float], p: int) -> np.ndarray:
    """Per-channel bandwidths, shape (p,), rad/s; raises ConfigError unless all are finite and > 0."""
    w = np.full(p, float(omega)) if np.ndim(omega) == 0 else np.asarray(omega, dtype=float)
    if w.shape != (p,) or not np.all(np.isfinite(w)) or np.any(w <= 0.0):
        raise ConfigError(f"'reference_omega' must be a number > 0 or a list of {p} numbers > 0 (rad/s), got {omega!r}")
    return w


def state_space(omega: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous model of all channels, state ``[r_1, r_1', r_2, r_2', ...]``.

    Returns
    -------
    A_r : ndarray, shape (2p, 2p)
    B_r : ndarray, shape (2p, p)
        Input: the step targets c.
    C_r : ndarray, shape (p, 2p)
        Output: r.
    """
    p = omega.size
    A_r = np.zeros((2 * p, 2 * p))
    B_r = np.zeros((2 * p, p))
    C_r = np.zeros((p, 2 * p))
    for j, w in enumerate(omega):
        A_r[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = [[0.0, 1.0], [-w * w, -2.0 * w]]
        B_r[2 * j + 1, j] = w * w
        C_r[j, 2 * j] = 1.0
    return A_r, B_r, C_r


class ReferenceModel:
    """Discrete, exact (ZOH) reference models for p channels.

    Parameters
    ----------
    omega : ndarray, shape (p,)
        Bandwidths, rad/s.
    dt : float
        Step, s (> 0).
    """

    def __init__(self, omega: np.ndarray, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"reference step 'dt' must be > 0 s, got {dt!r}")
        self.omega = np.asarray(omega, dtype=float)
        A_r, B_r, self.C_r = state_space(self.omega)
        self.Phi, self.Gamma = zoh(A_r, B_r, dt)
        self.dt = dt
        self.state = np.zeros(2 * self.omega.size)

    @property
    def r(self) -> np.ndarray:
        """Current shaped reference, shape (p,)."""
        return self.C_r @ self.state

    def step(self, target: np.ndarray) -> np.ndarray:
        """Advance one step holding ``target`` (shape (p,)); returns the new r."""
        self.state = self.Phi @ self.state + self.Gamma @ target
        return self.r


@dataclass(frozen=True)
class Scenario:
    """Piecewise-constant step targets: ``targets[k]`` holds from ``times[k]`` on.

    Attributes
    ----------
    times : ndarray, shape (k,)
        Non-decreasing switch times, s, the first one >= 0.
    targets : ndarray, shape (k, p)
        Targets in reference units (m/s, rad).
    duration : float
        Length of the run, s.
    """

    times: np.ndarray
    targets: np.ndarray
    duration: float

    def target_at(self, t: float) -> np.ndarray:
        """Target in force at time t (zero before the first switch)."""
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        return self.targets[k] if k >= 0 else np.zeros(self.targets.shape[1])


def paper_scenario(p: int = 4, duration: float = 20.0) -> Scenario:
    """Return the paper's test: steps on u, v, w and psi at t = 1 s, on the boundary of E(R) of eq. 25 (c^T R c = 1)."""
    target = np.array([5.0, 2.0, 2.0, math.pi / 8])[:p]
    return Scenario(times=np.array([1.0]), targets=target[None, :], duration=duration)


def parse_scenario(data: object, p: int, source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping ``{duration: s, steps: [{t: s, target: [p numbers]}, ...]}``."""
    if not isinstance(data, dict) or set(data) - {"duration", "steps"} or "steps" not in data:
        raise ConfigError(f"{source}: a scenario is a mapping with keys 'duration' and 'steps'")
    duration = data.get("duration")
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (0 < duration <= 3600):
        raise ConfigError(f"{source}: 'duration' must be a number in (0, 3600] s, got {duration!r}")
    steps = data["steps"]
    if not isinstance(steps, list) or not steps:
        raise ConfigError(f"{source}: 'steps' must be a non-empty list")
    times, targets = [], []
    for k, step in enumerate(steps):
        if not isinstance(step, dict) or set(step) != {"t", "target"}:
            raise ConfigError(f"{source}: steps[{k}] must be a mapping with exactly 't' and 'target'")
        t, target = step["t"], step["target"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not (0 <= t <= duration):
            raise ConfigError(f"{source}: steps[{k}].t must be in [0, duration={duration}] s, got {t!r}")
        if times and t < times[-1]:
            raise ConfigError(f"{source}: steps[{k}].t={t} is before the previous step ({times[-1]})")
        if (
            not isinstance(target, list)
            or len(target) != p
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in target)
        ):
            raise ConfigError(f"{source}: steps[{k}].target must be a list of {p} finite numbers, got {target!r}")
        times.append(float(t))
        targets.append([float(v) for v in target])
    return Scenario(times=np.array(times), targets=np.array(targets), duration=float(duration))
