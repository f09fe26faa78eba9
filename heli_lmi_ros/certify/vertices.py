"""Certificates of one controller ``u = K x_a + L r`` at every vertex of an uncertainty set.

Per vertex (from K, L alone, with :mod:`heli_lmi_ros.certify.continuous`): closed-loop eigenvalues,
``||T_rz||_inf`` and the exact step-set worst ``|u_i|``; the worst vertex of each is reported
and ``all_passed`` holds only when every vertex passes every check.

Per-vertex eigenvalues do not prove stability of the models *between* the vertices (a convex
combination of Hurwitz matrices need not be Hurwitz).  A common Lyapunov matrix does: if
``A_v^T P + P A_v < 0`` at every vertex, the inequality is affine in A, so it holds on the
convex hull, which contains every model of the set (:mod:`heli_lmi_ros.model.uncertainty`).  That
quadratic-stability check is an SDP (cvxpy + Clarabel) whose returned P is re-checked with
numpy before it counts.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from heli_lmi_ros.certify.continuous import closed_loop, hinf_norm, step_set_worst_case
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.model.hover import HeliModel

#: A re-checked Lyapunov inequality must hold with this relative margin to count.
LYAPUNOV_MARGIN = 1e-9


def augmented(system: TrackingSystem, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A_a`` and ``B2`` of eq. 3 with the plant block replaced by (A, B), leading batch axes allowed.

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n, m)

    Returns
    -------
    A_a : ndarray, shape (..., n+p, n+p)
    B2 : ndarray, shape (..., n+p, m)
    """
    n = system.n
    A_a = np.broadcast_to(system.A_a, (*A.shape[:-2], *system.A_a.shape)).copy()
    B2 = np.broadcast_to(system.B2, (*B.shape[:-2], *system.B2.shape)).copy()
    A_a[..., :n, :n] = A
    B2[..., :n, :] = B
    return A_a, B2


def vertex_system(system: TrackingSystem, model: HeliModel) -> TrackingSystem:
    """Build the tracking system of ``model`` with the weights and tracked states of ``system``."""
    A_a, B2 = augmented(system, model.A, model.B)
    return replace(system, A_a=A_a, B2=B2)


def _decay_rate(P: np.ndarray, A_cl: Sequence[np.ndarray]) -> float | None:
    """Decay rate of ``V = x^T P x`` proven on the hull: ``min_v -lambda_max(P^-1/2 He(P A_v) P^-1/2) / 2``, 1/s.

    None when P (symmetrised) is not positive definite.
    """
    P = (P + P.T) / 2.0
    try:
        Li = np.linalg.inv(np.linalg.cholesky(P))  # P^-1/2 up to an orthogonal factor
    except np.linalg.LinAlgError:
        return None
    return -max(float(np.linalg.eigvalsh(Li @ (A.T @ P + P @ A) @ Li.T).max()) for A in A_cl) / 2.0


def common_lyapunov(A_cl: Sequence[np.ndarray], solver: str = "CLARABEL", iterations: int = 6) -> dict[str, Any]:
    """Quadratic stability of the convex hull of ``A_cl`` (closed-loop matrices, each (N, N)), and its decay rate.

    First ``min t  s.t.  I <= P <= t I,  A_v^T P + P A_v <= -I`` at every vertex; then
    ``iterations`` bisection steps on ``alpha`` of ``P >= I, A_v^T P + P A_v + 2 alpha P <= 0``.
    Every returned P is re-checked with numpy (:func:`_decay_rate`); only re-checked values count.
    A common P cannot prove more than the slowest vertex's own decay, ``decay_rate_upper``.

    Returns
    -------
    dict
        ``holds`` (a re-checked P with decay rate > 0 exists), ``decay_rate`` (the best re-checked
        rate, 1/s), ``decay_rate_upper`` (1/s), ``cond_P``, ``solver_status``, ``reason``.
    """
    import cvxpy as cp

    N = A_cl[0].shape[0]
    eye = np.eye(N)
    P = cp.Variable((N, N), symmetric=True)
    t = cp.Variable()
    alpha = cp.Parameter(nonneg=True)
    first = cp.Problem(cp.Minimize(t), [P >> eye, P << t * eye] + [A.T @ P + P @ A << -eye for A in A_cl])
    decay = cp.Problem(cp.Minimize(0), [P >> eye] + [A.T @ P + P @ A + 2 * alpha * P << 0 for A in A_cl])
    upper = min(float(-np.linalg.eigvals(A).real.max()) for A in A_cl)
    best: dict[str, Any] = {"rate": None, "P": None}

    def solve(prob: cp.Problem) -> str:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=solver)
            except cp.error.SolverError:
                return "solver_error"
        if P.value is not None:
            rate = _decay_rate(P.value, A_cl)
            if rate is not None and rate > LYAPUNOV_MARGIN and (best["rate"] is None or rate > best["rate"]):
                best.update(rate=rate, P=(P.value + P.value.T) / 2.0)
        return prob.status

    status = solve(first)
    if best["rate"] is None:
        return {
            "holds": False,
            "reason": f"no re-checked common P ({status})",
            "decay_rate": None,
            "decay_rate_upper": upper,
            "cond_P": None,
            "solver_status": status,
        }
    lo, hi = best["rate"], upper
    for _ in range(iterations):
        alpha.value = (lo + hi) / 2.0
        if solve(decay) in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            lo = alpha.value
        else:
            hi = alpha.value
    lam = np.linalg.eigvalsh(best["P"])
    return {
        "holds": True,
        "reason": "",
        "decay_rate": best["rate"],
        "decay_rate_upper": upper,
        "cond_P": float(lam.max() / lam.min()),
        "solver_status": status,
    }


def certify_vertices(
    system: TrackingSystem,
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    vertices: Sequence[HeliModel],
    gamma: float | None = None,
) -> dict[str, Any]:
    """Every certificate at every vertex, the worst vertex of each, and quadratic stability.

    Parameters
    ----------
    system : TrackingSystem
        The nominal design's system (weights, tracked states).
    K : ndarray, shape (m, n+p)
    L : ndarray, shape (m, p)
    R : ndarray, shape (p, p)
        Step set ``c^T R c <= 1`` of the saturation check.
    omega : ndarray, shape (p,)
        Reference-model bandwidths, rad/s.
    vertices : sequence of HeliModel
        From :meth:`heli_lmi_ros.model.uncertainty.UncertaintySet.vertices`.
    gamma : float, optional
        A vertex passes the tracking check when ``||T_rz||_inf <= gamma``; None: only finiteness.

    Returns
    -------
    dict
        ``vertices`` (name, max_real_eig, hinf_norm, step_set_bound per vertex), ``worst``
        (vertex and value of each check), ``quadratic_stability``, ``all_passed``, ``criteria``.
    """
    rows, A_cl = [], []
    for v in vertices:
        sys_v = vertex_system(system, v)
        cl = closed_loop(sys_v, K, L)
        A_cl.append(cl.A)
        max_re = float(np.linalg.eigvals(cl.A).real.max())
        hinf = hinf_norm(cl)[0] if max_re < 0.0 else math.inf
        step = step_set_worst_case(sys_v, K, L, R, omega).bound if max_re < 0.0 else np.full(K.shape[0], math.inf)
        ok_hinf = math.isfinite(hinf) and (gamma is None or hinf <= gamma * (1.0 + 1e-6))
        rows.append(
            {
                "name": v.name,
                "max_real_eig": max_re,
                "hinf_norm": hinf,
                "step_set_bound": step.tolist(),
                "passed": bool(max_re < 0.0 and ok_hinf and step.max() <= 1.0),
            }
        )

    def worst(value: Any) -> dict[str, Any]:
        k = int(np.argmax([value(r) for r in rows]))
        return {"vertex": k, "name": rows[k]["name"], "value": value(rows[k])}

    qs = common_lyapunov(A_cl)
    return {
        "vertex_count": len(rows),
        "vertices": rows,
        "worst": {
            "max_real_eig": worst(lambda r: r["max_real_eig"]),
            "hinf_norm": worst(lambda r: r["hinf_norm"]),
            "step_set_bound": worst(lambda r: max(r["step_set_bound"])),
        },
        "quadratic_stability": qs,
        "all_passed": bool(all(r["passed"] for r in rows) and qs["holds"]),
        "criteria": "every vertex Hurwitz, ||T_rz||_inf finite"
        + ("" if gamma is None else f" and <= gamma = {gamma:.6g}")
        + ", step-set worst |u_i| <= 1; a common Lyapunov matrix for the hull",
    }
