"""Certificates of one controller ``u = K x_a + L r`` at every vertex of an uncertainty set.

Per vertex (from K, L alone, with :mod:`heli_lmi_ros.certify.continuous`): closed-loop eigenvalues,
``||T_rz||_inf`` and the exact step-set worst ``|u_i|`` (every vertex's at once); the worst vertex of each is reported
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

from heli_lmi_ros.certify.continuous import StepWorstCase, closed_loop, hinf_norm, step_set_worst_cases
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.model.hover import HeliModel

#: A re-checked Lyapunov inequality must hold with this relative margin to count.
LYAPUNOV_MARGIN = 1e-9
#: Vertices a cutting-plane round adds to an active set: the most violated first (stage 1, stage 2, certificates).
CUTS_PER_ROUND = 4


#: Step-set certificates computed, by their exact inputs; at most STEP_SET_MEMO of them are kept.
_STEP_SETS: dict[tuple[bytes, ...], StepWorstCase] = {}
STEP_SET_MEMO = 1024


def step_set_at(
    system: TrackingSystem, K: np.ndarray, L: np.ndarray, R: np.ndarray, omega: np.ndarray
) -> StepWorstCase:
    """:func:`certify.continuous.step_set_worst_case` of ``system`` under (K, L), each loop computed once."""
    return step_sets_at([system], K, L, R, omega)[0]


def step_sets_at(
    systems: Sequence[TrackingSystem], K: np.ndarray, L: np.ndarray, R: np.ndarray, omega: np.ndarray
) -> list[StepWorstCase]:
    """:func:`certify.continuous.step_set_worst_case` of each system under (K, L), each loop computed once.

    The robust design's last check and the vertex certificates afterwards ask for the same loops (the final K, L
    at every vertex).  The result is a function of the closed loop's (A, B), K, L, R and omega alone, so it is
    remembered by their bytes and shapes: the same computation, not a copy of the design's numbers.  The loops
    not seen before are computed together (:func:`certify.continuous.step_set_worst_cases`).
    """
    keys = []
    for s in systems:
        cl = closed_loop(s, K, L)
        arrays = (cl.A, cl.B, K, L, R, omega)
        keys.append(tuple(repr(a.shape).encode() + np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays))
    found = {key: _STEP_SETS[key] for key in keys if key in _STEP_SETS}
    new = {key: s for key, s in zip(keys, systems, strict=True) if key not in found}
    if new:
        found.update(zip(new, step_set_worst_cases(list(new.values()), K, L, R, omega), strict=True))
        if len(_STEP_SETS) + len(new) > STEP_SET_MEMO:
            _STEP_SETS.clear()
        _STEP_SETS.update((key, found[key]) for key in list(new)[:STEP_SET_MEMO])
    return [found[key] for key in keys]


def most_violated(excess: np.ndarray, active: Sequence[int]) -> list[int]:
    """Return the indices of the largest positive ``excess`` outside ``active`` (at most CUTS_PER_ROUND)."""
    order = [int(i) for i in np.argsort(-excess) if excess[i] > 0.0 and int(i) not in set(active)]
    return order[:CUTS_PER_ROUND]


def vertex_solver_options(solver: str) -> dict[str, Any]:
    """Solver options of the SDPs over many vertices: Clarabel's supernodal (faer) factorisation, one thread.

    Their KKT systems couple every LMI through X, W; faer factors them 2-2.5x faster than the default
    QDLDL (same iterations; 16 vertices measured), and one thread keeps the result deterministic.
    """
    return {"direct_solve_method": "faer", "max_threads": 1} if solver == "CLARABEL" else {}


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


def vertex_rates(P: np.ndarray, A_cl: np.ndarray) -> np.ndarray | None:
    """Decay rate of ``V = x^T P x`` proven at each closed loop of the stack ``A_cl`` (V, N, N), 1/s.

    ``-lambda_max(P^-1/2 He(P A_v) P^-1/2) / 2`` per vertex, shape (V,); the hull's rate is their minimum
    (the inequality is affine in A).  None when P (symmetrised) is not positive definite.
    """
    P = (P + P.T) / 2.0
    try:
        Li = np.linalg.inv(np.linalg.cholesky(P))  # P^-1/2 up to an orthogonal factor
    except np.linalg.LinAlgError:
        return None
    PA = P @ A_cl
    return -np.linalg.eigvalsh(Li @ (PA + np.swapaxes(PA, -1, -2)) @ Li.T)[:, -1] / 2.0


def common_lyapunov(
    A_cl: Sequence[np.ndarray],
    solver: str = "CLARABEL",
    iterations: int = 6,
    cutting_plane: bool = True,
    candidate: np.ndarray | None = None,
) -> dict[str, Any]:
    """Quadratic stability of the convex hull of ``A_cl`` (closed-loop matrices, each (N, N)), and its decay rate.

    First ``min t  s.t.  I <= P <= t I,  A_v^T P + P A_v <= -I`` at every vertex; then
    ``iterations`` bisection steps on ``alpha`` of ``P >= I, A_v^T P + P A_v + 2 alpha P <= 0``.
    Every returned P is re-checked with numpy at every vertex (:func:`vertex_rates`); only re-checked
    values count.  A common P cannot prove more than the slowest vertex's own decay, ``decay_rate_upper``.

    With ``cutting_plane`` the SDPs carry the active vertices only, first the CUTS_PER_ROUND slowest
    (largest spectral abscissa); a vertex whose re-check fails the SDP's inequality (phase 1: rate below
    1/2 of P's scale, a bisection step: below alpha) joins them and the step is solved again.  An
    infeasible relaxation proves the all-vertex SDP infeasible, and a re-checked P holds at every vertex,
    so the verdicts are those of the all-vertex SDPs.

    A ``candidate`` P (the robust design's stage-1 ``X^-1``) that the numpy re-check accepts at every
    vertex is the certificate, with its re-checked rate, and no SDP is solved: on the packaged 64-vertex
    set the bisection's SDPs (28 vertices binding) cost several times the whole design.

    Returns
    -------
    dict
        ``holds`` (a re-checked P with decay rate > 0 exists), ``decay_rate`` (the best re-checked
        rate, 1/s), ``decay_rate_upper`` (1/s), ``cond_P``, ``solver_status``, ``reason``, ``sdp_solves``,
        ``active_vertices`` (indices, in the order they were added) and ``rounds`` (re-solves after a cut).
    """
    import cvxpy as cp

    A_all = np.asarray(A_cl, dtype=float)
    V, N = A_all.shape[:2]
    eye = np.eye(N)
    abscissa = np.linalg.eigvals(A_all).real.max(axis=1)
    upper = float(-abscissa.max())
    active = [int(i) for i in np.argsort(-abscissa)[:CUTS_PER_ROUND]] if cutting_plane else list(range(V))
    best: dict[str, Any] = {"rate": None, "P": None}
    count = {"solves": 0, "rounds": 0}
    P = cp.Variable((N, N), symmetric=True)
    t = cp.Variable()
    alpha = cp.Parameter(nonneg=True)

    built: dict[tuple[int, int], cp.Problem] = {}  # (phase, active vertices): alpha is a Parameter

    def problem(phase: int) -> cp.Problem:
        if (phase, len(active)) not in built:
            A = A_all[active]
            built[phase, len(active)] = (
                cp.Problem(cp.Minimize(t), [P >> eye, P << t * eye] + [a.T @ P + P @ a << -eye for a in A])
                if phase == 0
                else cp.Problem(cp.Minimize(0), [P >> eye] + [a.T @ P + P @ a + 2 * alpha * P << 0 for a in A])
            )
        return built[phase, len(active)]

    def solve(phase: int) -> str:
        """Solve phase 0 (min t) or 1 (decay alpha), adding the violated vertices until none is."""
        while True:
            prob = problem(phase)
            count["solves"] += 1
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    prob.solve(solver=solver, **vertex_solver_options(solver))
                except cp.error.SolverError:
                    return "solver_error"
            if P.value is None or prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                return prob.status
            rates = vertex_rates(P.value, A_all)
            if rates is None:
                return prob.status
            rate = float(rates.min())
            if rate > LYAPUNOV_MARGIN and (best["rate"] is None or rate > best["rate"]):
                best.update(rate=rate, P=(P.value + P.value.T) / 2.0)
            # the SDP's own inequality at every vertex: rate >= 1/(2 lambda_max(P)) (phase 0) or alpha
            need = 0.5 / float(np.linalg.eigvalsh(P.value).max()) if phase == 0 else float(alpha.value)
            added = most_violated(need * (1.0 - 1e-6) - rates, active) if cutting_plane else []
            if not added:
                return prob.status
            active.extend(added)
            count["rounds"] += 1

    rates = None if candidate is None else vertex_rates(candidate, A_all)
    if rates is not None and rates.min() > LYAPUNOV_MARGIN:
        best.update(rate=float(rates.min()), P=(candidate + candidate.T) / 2.0)
        status = "candidate re-checked"
        iterations, active = 0, []
    else:
        status = solve(0)
    if best["rate"] is not None:
        lo, hi = best["rate"], upper
        for _ in range(iterations):
            alpha.value = (lo + hi) / 2.0
            if solve(1) in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                lo = alpha.value
            else:
                hi = alpha.value
    trace = {"sdp_solves": count["solves"], "rounds": count["rounds"], "active_vertices": list(active)}
    if best["rate"] is None:
        return {
            "holds": False,
            "reason": f"no re-checked common P ({status})",
            "decay_rate": None,
            "decay_rate_upper": upper,
            "cond_P": None,
            "solver_status": status,
            **trace,
        }
    lam = np.linalg.eigvalsh(best["P"])
    return {
        "holds": True,
        "reason": "",
        "decay_rate": best["rate"],
        "decay_rate_upper": upper,
        "cond_P": float(lam.max() / lam.min()),
        "solver_status": status,
        **trace,
    }


def certify_vertices(
    system: TrackingSystem,
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    vertices: Sequence[HeliModel],
    gamma: float | None = None,
    lyapunov_candidate: np.ndarray | None = None,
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
    lyapunov_candidate : ndarray, shape (n+p, n+p), optional
        A common Lyapunov matrix to try first (:func:`common_lyapunov`'s ``candidate``), re-checked at every vertex.

    Returns
    -------
    dict
        ``vertices`` (name, max_real_eig, hinf_norm, step_set_bound per vertex), ``worst``
        (vertex and value of each check), ``quadratic_stability``, ``all_passed``, ``criteria``.
    """
    # the closed loops and their eigenvalues for the whole stack at once; the norm and step set of the stable ones
    A_a, B2 = augmented(system, np.array([v.A for v in vertices]), np.array([v.B for v in vertices]))
    A_cl = A_a + B2 @ K
    abscissa = np.linalg.eigvals(A_cl).real.max(axis=1)
    systems = [replace(system, A_a=A_v, B2=B_v) for A_v, B_v in zip(A_a, B2, strict=True)]
    stable = np.nonzero(abscissa < 0.0)[0].tolist()
    steps = dict(zip(stable, step_sets_at([systems[i] for i in stable], K, L, R, omega), strict=True))
    rows = []
    for i, (v, sys_v, max_re) in enumerate(zip(vertices, systems, abscissa.tolist(), strict=True)):
        hinf = hinf_norm(closed_loop(sys_v, K, L))[0] if max_re < 0.0 else math.inf
        step = steps[i].bound if max_re < 0.0 else np.full(K.shape[0], math.inf)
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

    qs = common_lyapunov(A_cl, candidate=lyapunov_candidate)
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
