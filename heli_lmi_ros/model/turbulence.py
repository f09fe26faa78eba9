"""Atmospheric turbulence: the Dryden model of MIL-F-8785C at low altitude, exactly discretised, seeded.

Spectra (one-sided, temporal frequency omega in rad/s, convection speed V; each integrates to sigma^2)::

    Phi_u(omega) = sigma_u^2 2 L_u / (pi V) / (1 + (L_u omega / V)^2)
    Phi_v(omega) = sigma_v^2 L_v / (pi V) (1 + 3 (L_v omega / V)^2) / (1 + (L_v omega / V)^2)^2

and Phi_w as Phi_v with L_w, sigma_w.  Low altitude (MIL-F-8785C 3.7.2.3, h in ft, 10 < h < 1000 ft)::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W_20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

with W_20 the mean wind speed at 20 ft (light 15 kt, moderate 30 kt, severe 45 kt).  u is along the mean
wind, v across it, w down.

Hover.  The spectra rest on Taylor's frozen-turbulence hypothesis: the gust field is convected past the
vehicle at V, and V -> 0 would freeze the eddies (time constants L / V without bound).  A hovering
helicopter in wind sits in air that moves at the mean wind, so the convection speed here is the mean
airspeed, the vehicle's velocity relative to the air mass including the steady wind, floored at
``min_speed``: below it the gusts keep the time scale of ``min_speed`` (default 1 m/s, a documented
engineering floor, not part of MIL-F-8785C).

The filters are discretised exactly for a white-noise input held over nothing: the state covariance
increment is Van Loan's integral, so the sampled sequence has the continuous spectrum's covariance at any
step and any V (no Euler error), and the stationary variance of every component is sigma^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from heli_lmi_ros.errors import ConfigError

FT = 0.3048  # m
KT = 0.514444  # m/s
#: W_20 of MIL-F-8785C's light, moderate and severe turbulence, m/s.
W20 = {"light": 15.0 * KT, "moderate": 30.0 * KT, "severe": 45.0 * KT}


@dataclass(frozen=True)
class DrydenScales:
    """Scale lengths (m) and intensities (m/s) of the three components, u (along the wind), v, w."""

    L: tuple[float, float, float]
    sigma: tuple[float, float, float]


def low_altitude_scales(altitude: float, w20: float) -> DrydenScales:
    """Return MIL-F-8785C's low-altitude Dryden scales at ``altitude`` (m) for the wind ``w20`` at 20 ft (m/s).

    Raises
    ------
    ConfigError
        Altitude outside the low-altitude model's 10-1000 ft (3.05-304.8 m), or a negative or non-finite wind.
    """
    if not (math.isfinite(altitude) and 10.0 * FT <= altitude <= 1000.0 * FT):
        raise ConfigError(
            f"'turbulence_altitude' must be in [{10.0 * FT:.3g}, {1000.0 * FT:.4g}] m (MIL-F-8785C low altitude, "
            f"10-1000 ft), got {altitude!r}"
        )
    if not (math.isfinite(w20) and w20 >= 0.0):
        raise ConfigError(f"'turbulence_w20' must be a wind speed >= 0 m/s, got {w20!r}")
    h = altitude / FT
    k = 0.177 + 0.000823 * h
    L_uv = h / k**1.2 * FT
    sigma_w = 0.1 * w20
    sigma_uv = sigma_w / k**0.4
    return DrydenScales((L_uv, L_uv, h * FT), (sigma_uv, sigma_uv, sigma_w))


def dryden_psd(omega: np.ndarray, L: float, sigma: float, V: float, longitudinal: bool) -> np.ndarray:
    """Return the one-sided Dryden spectrum (module docstring) at omega (rad/s), (m/s)^2 / (rad/s)."""
    x = (L * np.asarray(omega, dtype=float) / V) ** 2
    if longitudinal:
        return sigma**2 * 2.0 * L / (math.pi * V) / (1.0 + x)
    return sigma**2 * L / (math.pi * V) * (1.0 + 3.0 * x) / (1.0 + x) ** 2


def _filter(L: float, sigma: float, V: float, longitudinal: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space (A, B, C) of the shaping filter whose output, for white noise of intensity pi, has the spectrum.

    The intensity pi is MIL-F-8785C's normalisation (a unit one-sided white spectrum over omega):
    ``H_u = sigma sqrt(2 L / (pi V)) / (1 + T s)`` and ``H_v = sigma sqrt(L / (pi V)) (1 + sqrt(3) T s) / (1 + T s)^2``,
    ``T = L / V``.
    """
    T = L / V
    if longitudinal:
        g = sigma * math.sqrt(2.0 * L / (math.pi * V))
        return np.array([[-1.0 / T]]), np.array([[1.0]]), np.array([[g / T]])
    g = sigma * math.sqrt(L / (math.pi * V))
    # controllable form of g (1 + sqrt(3) T s) / (T s + 1)^2
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[g / T**2, g * math.sqrt(3.0) / T]])
    return A, B, C


def _van_loan(A: np.ndarray, BBt: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``Phi = e^{A dt}`` and ``Q_d = int_0^dt e^{A s} B B^T e^{A^T s} ds`` (Van Loan, 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, BBt, A.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


class DrydenTurbulence:
    """Gust velocities (u along the mean wind, v across it, w down), m/s, one exact step at a time.

    Parameters
    ----------
    scales : DrydenScales
    seed : int
        The gusts of a seed are the same on every run.
    min_speed : float
        Floor of the convection speed, m/s (module docstring, "Hover").
    """

    def __init__(self, scales: DrydenScales, seed: int, min_speed: float = 1.0) -> None:
        if not (math.isfinite(min_speed) and min_speed > 0.0):
            raise ConfigError(f"'turbulence_min_speed' must be a speed > 0 m/s, got {min_speed!r}")
        self.scales, self.min_speed = scales, min_speed
        self.rng = np.random.default_rng(seed)
        self.x = [np.zeros(1), np.zeros(2), np.zeros(2)]
        self._cache: dict[tuple[float, float], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        self._started = False

    def _steps(self, V: float, dt: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        key = (V, dt)
        if key not in self._cache:
            out = []
            for j, (L, sigma) in enumerate(zip(self.scales.L, self.scales.sigma, strict=True)):
                A, B, C = _filter(L, sigma, V, longitudinal=j == 0)
                Phi, Q = _van_loan(A, math.pi * B @ B.T, dt)
                out.append((Phi, np.linalg.cholesky(Q), C))
            if len(self._cache) > 64:  # a varying airspeed: keep the recent ones only
                self._cache.clear()
            self._cache[key] = out
        return self._cache[key]

    def stationary_covariances(self, V: float) -> list[np.ndarray]:
        """Return each filter's stationary state covariance at convection speed V (Lyapunov equation)."""
        V = max(V, self.min_speed)
        out = []
        for j, (L, sigma) in enumerate(zip(self.scales.L, self.scales.sigma, strict=True)):
            A, B, _ = _filter(L, sigma, V, longitudinal=j == 0)
            out.append(solve_continuous_lyapunov(A, -math.pi * B @ B.T))
        return out

    def step(self, airspeed: float, dt: float) -> np.ndarray:
        """Advance by dt (s) at the mean airspeed (m/s); return the gust velocity (3,), m/s.

        The first call draws the filter states from their stationary distribution, so the gusts are
        stationary from the start (no transient from zero).
        """
        V = max(float(airspeed), self.min_speed)
        steps = self._steps(V, dt)
        if not self._started:
            for j, P in enumerate(self.stationary_covariances(V)):
                self.x[j] = np.linalg.cholesky(P) @ self.rng.standard_normal(P.shape[0])
            self._started = True
        out = np.empty(3)
        for j, (Phi, G, C) in enumerate(steps):
            self.x[j] = Phi @ self.x[j] + G @ self.rng.standard_normal(Phi.shape[0])
            out[j] = (C @ self.x[j])[0]
        return out
