"""LQI baseline: Riccati state feedback on ``x_a = [x; xi]`` (eq. 2-3), no feedforward (L = 0).

``K = -R_u^-1 B2^T P`` with ``A_a^T P + P A_a - P B2 R_u^-1 B2^T P + Q = 0``,
``Q = diag(q_x I_n, w I_p)``, ``R_u = I``.  The integral weight w is tuned so the exact step-set
worst case (:func:`certify.step_set_worst_case`) equals a given value.

On a sampled design model (the loop that flies) the same cost is sampled, ``sum_k Ts (x_a^T Q x_a + |u|^2)``,
with no weight on the servo and delay states (:class:`SampledLQI`), and the integral weight is the largest
that meets the same margin requirements and authority as the tracking design (:func:`flying_lqi`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import solve_continuous_are, solve_discrete_are
from scipy.optimize import brentq

from heli_lmi_ros.certify.continuous import step_set_worst_case
from heli_lmi_ros.certify.sampled import step_set
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.design.margin_search import margin_weight, meets_margins
from heli_lmi_ros.design.result import Status, SynthesisResult
from heli_lmi_ros.errors import SynthesisError

if TYPE_CHECKING:  # the pipeline imports this module: Design is an annotation here
    from heli_lmi_ros.pipeline import Design

#: State weight on x (the baseline: 1e-3 I).
STATE_WEIGHT = 1e-3
#: Integral weights searched by :func:`flying_lqi`.
LQI_WEIGHT_RANGE = (1e-4, 1e6)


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


class SampledLQI:
    """The LQI Riccati problem on a sampled design model (``sys.Ts > 0``), as a stage-1 solver ``solve(w)``."""

    def __init__(self, sys: TrackingSystem, n_plant: int, state_weight: float = STATE_WEIGHT) -> None:
        self.sys, self.n_plant, self.state_weight = sys, n_plant, state_weight

    def solve(self, weight: float) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """K (m, N), P (N, N) and a status at integral weight ``weight``; (None, None, reason) on failure."""
        s, n = self.sys, self.n_plant
        q = np.zeros(s.n + s.p)
        q[:n], q[s.n :] = self.state_weight, weight  # servo and delay states: unweighted (stable, known)
        try:
            P = solve_discrete_are(s.A_a, s.B2, s.Ts * np.diag(q), s.Ts * np.eye(s.m))
        except (np.linalg.LinAlgError, ValueError) as exc:
            return None, None, f"riccati_failed: {exc}"
        K = -np.linalg.solve(s.Ts * np.eye(s.m) + s.B2.T @ P @ s.B2, s.B2.T @ P @ s.A_a)
        return K, P, "riccati"


def flying_lqi(design: Design) -> SynthesisResult:
    """Tune the LQI of the loop that flies as the sampled tracking design is: the same margins, the same authority.

    Its integral weight is the largest (:func:`~heli_lmi_ros.design.margin_search.margin_weight`, from 1)
    whose gains pass :func:`~heli_lmi_ros.design.margin_search.meets_margins` and whose rigorous step-set
    worst command or servo output on the loop that flies is within the design's ``authority_margin``.
    L = 0, lags ``(0,)``.
    """
    spec, sys = design.loop, design.system
    C_t = sys.C_t[:, : spec.model.A.shape[0]]
    authority = design.tracking.authority_margin
    L = np.zeros((sys.m, sys.p))

    def ok(K: np.ndarray) -> bool:
        if not meets_margins(spec, K, C_t):
            return False
        return float(step_set(spec.loop(K, L, C_t), design.R, design.omega, C_t).bound.max()) <= authority

    t0 = time.perf_counter()
    found = margin_weight(SampledLQI(sys, spec.model.A.shape[0]), ok, 1.0, LQI_WEIGHT_RANGE)
    if found is None:
        return SynthesisResult(
            status=Status.INFEASIBLE,
            reason=f"no LQI integral weight in {LQI_WEIGHT_RANGE} meets the margins and the authority",
            mode="lqi",
            design="lqi",
        )
    w, K, _, status, solves = found
    return SynthesisResult(
        status=Status.OPTIMAL,
        reason="",
        mode="lqi",
        K=K,
        L=L,
        solver="scipy DARE",
        solver_status=status,
        solve_time_s=time.perf_counter() - t0,
        solves=solves,
        design="lqi",
        decay_rate=0.0,
        authority_margin=authority,
        report={"integral_weight": w},
    )
