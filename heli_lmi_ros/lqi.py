"""LQI baseline: Riccati state feedback on ``x_a = [x; xi]`` (eq. 2-3), no feedforward (L = 0).

``K = -R_u^-1 B2^T P`` with ``A_a^T P + P A_a - P B2 R_u^-1 B2^T P + Q = 0``,
``Q = diag(q_x I_n, w I_p)``, ``R_u = I``.  The integral weight w is tuned so the exact step-set
worst case (:func:`certify.step_set_worst_case`) equals a given value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are
from scipy.optimize import brentq

from heli_lmi_ros.certify import step_set_worst_case
from heli_lmi_ros.errors import SynthesisError
from heli_lmi_ros.tracking import TrackingSystem

#: State weight on x (the issue's baseline: 1e-3 I).
STATE_WEIGHT = 1e-3


@dataclass(frozen=True)
class LQI:
    """An LQI gain.

    Attributes
    ----------
    K : ndarray, shape (m, n+p)
    L : ndarray, shape (m, p)
        Zero (no feedforward).
    P : ndarray, shape (n+p, n+p)
        Stabilising ARE solution.
    Q : ndarray, shape (n+p, n+p)
    weight : float
        w, the weight on xi in Q.
    step_set_bound : ndarray, shape (m,)
        Rigorous exact step-set worst ``|u_i|``.
    """

    K: np.ndarray
    L: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    weight: float
    step_set_bound: np.ndarray


def lqi_gain(sys: TrackingSystem, weight: float, state_weight: float = STATE_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """K (m, n+p) and P (n+p, n+p) of the LQI problem with integral weight ``weight``."""
    Q = np.diag(np.concatenate([np.full(sys.n, state_weight), np.full(sys.p, weight)]))
    P = solve_continuous_are(sys.A_a, sys.B2, Q, np.eye(sys.m))
    return -sys.B2.T @ P, P


def tuned_lqi(
    sys: TrackingSystem,
    R: np.ndarray,
    omega: np.ndarray,
    worst: float,
    weight_range: tuple[float, float] = (1.0, 1e6),
    state_weight: float = STATE_WEIGHT,
) -> LQI:
    """LQI whose max_i step-set bound equals ``worst`` (Brent's method on log w, to 1e-4 in log w).

    Raises
    ------
    SynthesisError
        ``worst`` is outside the bounds reachable on ``weight_range``.
    """

    def bound(log_w: float) -> np.ndarray:
        K, _ = lqi_gain(sys, math.exp(log_w), state_weight)
        return step_set_worst_case(sys, K, np.zeros((sys.m, sys.p)), R, omega).bound

    def excess(log_w: float) -> float:
        return float(bound(log_w).max()) - worst

    lo, hi = (math.log(v) for v in weight_range)
    f_lo, f_hi = excess(lo), excess(hi)
    if f_lo > 0.0 or f_hi < 0.0:
        raise SynthesisError(
            f"LQI: step-set worst case {worst:.4g} is outside [{f_lo + worst:.4g}, {f_hi + worst:.4g}] "
            f"reachable with integral weights in [{weight_range[0]:g}, {weight_range[1]:g}]"
        )
    log_w = brentq(excess, lo, hi, xtol=1e-4)
    K, P = lqi_gain(sys, math.exp(log_w), state_weight)
    Q = np.diag(np.concatenate([np.full(sys.n, state_weight), np.full(sys.p, math.exp(log_w))]))
    return LQI(K=K, L=np.zeros((sys.m, sys.p)), P=P, Q=Q, weight=math.exp(log_w), step_set_bound=bound(log_w))
