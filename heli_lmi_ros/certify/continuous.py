"""Independent certificates of a controller ``u = K x_a + L r``, computed from K and L.

None of these reuse the SDP's decision variables except where a certificate is *about*
them (the eq. 24 ellipsoid ``E(P)``, whose invariance is re-checked from scratch).

* closed-loop eigenvalues of ``A_a + B2 K``;
* ``||T_rz||_inf`` by the Boyd-Balakrishnan-Bruinsma-Steinbuch Hamiltonian iteration,
  cross-checked by a dense frequency sweep;
* the exact worst case of every ``|u_i(t)|`` over all step targets ``c^T R c <= 1`` shaped by
  the reference models from trim, with a rigorous tail bound past the simulated horizon;
* the eq. 24 bound on ``|u_i|`` over the product set ``x^T P x <= 1, r^T R r <= 1`` and the
  invariance of ``E(P)`` for every ``r(t)`` in the reference set;
* an invariant-set guarantee for arbitrary references, from an analysis SDP on the closed loop.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cholesky, schur, solve_continuous_lyapunov, solve_triangular
from scipy.optimize import minimize_scalar

from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.linalg import inverse_sqrt, zoh
from heli_lmi_ros.core.reference import state_space

#: Strictness margin of the analysis SDP's invariance LMI, above Clarabel's 1e-8 feasibility tolerance
#: (its point is re-checked by ellipsoid_invariance, which must come out < 0).
INVARIANCE_MARGIN = 1e-6
#: Relative accuracy of :func:`hinf_norm` (the BBBS iteration stops within 2 rtol): gamma must exceed
#: the computed norm by this factor before it is called an upper bound.
HINF_RTOL = 1e-8


@dataclass(frozen=True)
class ClosedLoop:
    """Closed loop of eq. 5: ``x_a' = A x_a + B r``, ``z = C x_a + D r``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def closed_loop(sys: TrackingSystem, K: np.ndarray, L: np.ndarray) -> ClosedLoop:
    """Closed-loop matrices of eq. 5 for gains K (m, n+p) and L (m, p)."""
    return ClosedLoop(
        A=sys.A_a + sys.B2 @ K,
        B=sys.B1 + sys.B2 @ L,
        C=sys.C + sys.D2 @ K,
        D=sys.D1 + sys.D2 @ L,
    )


def frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Return ``C (zI - A)^-1 B`` at the points z, shape (nz, p, m), through one complex Schur form of A.

    Back substitution on the triangular factor, row by row for all points at once: O(N^2) per point
    (a dense solve is O(N^3)) and no eigenvector basis, which a delay line's nilpotent shift (a Jordan
    block at 0) makes ill-conditioned.  z is ``j w`` for a continuous system, ``e^{j w Ts}`` for a sampled one.
    """
    T, Z = schur(A.astype(complex), output="complex")
    Bz, Cz = Z.conj().T @ B, C @ Z
    N = A.shape[0]
    X = np.zeros((z.size, N, B.shape[1]), dtype=complex)  # (zI - T) X = Bz at every point
    for i in range(N - 1, -1, -1):
        X[:, i] = (Bz[i] + np.einsum("j,kjb->kb", T[i, i + 1 :], X[:, i + 1 :])) / (z - T[i, i])[:, None]
    return Cz @ X


def sigma_max(cl: ClosedLoop, omega: np.ndarray) -> np.ndarray:
    """Largest singular value of ``G(j w) = C (j w I - A)^-1 B + D`` at each w (rad/s)."""
    G = frequency_response(cl.A, cl.B, cl.C, 1j * np.atleast_1d(np.asarray(omega, dtype=float))) + cl.D
    return np.linalg.norm(G, ord=2, axis=(1, 2))


def hinf_norm(cl: ClosedLoop, rtol: float = 1e-8) -> tuple[float, float]:
    """H-infinity norm by the BBBS Hamiltonian iteration.

    Returns
    -------
    norm : float
        ``||G||_inf`` to relative accuracy ``2 rtol``; ``inf`` if A is not Hurwitz.
    omega_peak : float
        Frequency (rad/s) where the peak was found.
    """
    A, B, C, D = cl.A, cl.B, cl.C, cl.D
    poles = np.linalg.eigvals(A)
    if poles.real.max() >= 0.0:
        return math.inf, math.nan
    cand = np.unique(np.concatenate([[0.0], np.abs(poles.imag), np.abs(poles)]))
    s = sigma_max(cl, cand)
    gl, w_peak = float(max(s.max(), np.linalg.norm(D, 2))), float(cand[int(np.argmax(s))])
    for _ in range(100):
        g = (1.0 + 2.0 * rtol) * gl
        Rinv = np.linalg.inv(g * g * np.eye(D.shape[1]) - D.T @ D)
        Ah = A + B @ Rinv @ D.T @ C
        H = np.block([[Ah, B @ Rinv @ B.T], [-C.T @ (np.eye(D.shape[0]) + D @ Rinv @ D.T) @ C, -Ah.T]])
        ev = np.linalg.eigvals(H)
        on_axis = np.abs(ev.real) <= 1e-7 * (1.0 + np.abs(ev))
        w = np.unique(np.round(np.abs(ev[on_axis].imag), 12))
        if w.size < 2:
            if w.size == 1:  # a touching pair: the peak is there
                sw = float(sigma_max(cl, w)[0])
                if sw > gl:
                    gl, w_peak = sw, float(w[0])
            return gl, w_peak
        mids = (w[:-1] + w[1:]) / 2.0
        sm = sigma_max(cl, mids)
        k = int(np.argmax(sm))
        if sm[k] <= gl * (1.0 + rtol):
            return gl, w_peak
        gl, w_peak = float(sm[k]), float(mids[k])
    return gl, w_peak


def sweep_norm(cl: ClosedLoop, w_min: float = 1e-4, w_max: float = 1e4, points: int = 4000) -> tuple[float, float]:
    """Peak of ``sigma_max`` over a log-spaced grid (a lower bound of the H-infinity norm)."""
    w = np.concatenate([[0.0], np.logspace(math.log10(w_min), math.log10(w_max), points)])
    s = sigma_max(cl, w)
    k = int(np.argmax(s))
    return float(s[k]), float(w[k])


@dataclass(frozen=True)
class StepWorstCase:
    """Worst case of ``|u_i(t)|`` over step targets ``c^T R c <= 1`` through the reference models.

    Attributes
    ----------
    peak : ndarray, shape (m,)
        ``max_t ||R^-1/2 h_i(t)||`` on the grid (attained by ``c_worst[i]``).
    bound : ndarray, shape (m,)
        Rigorous upper bound for all t >= 0: grid peak + ``dt^2/8`` times a matrix-exponential
        bound of ``sup ||h_i''||`` over each interval (not a grid estimate), or the tail bound past
        the horizon if larger.
    t_peak : ndarray, shape (m,)
        Time of the grid peak after the step, s.
    c_worst : ndarray, shape (m, p)
        The maximising step target per channel (on the boundary of E(R)).
    horizon : float
        Simulated horizon, s.
    dt : float
        Grid spacing, s.
    """

    peak: np.ndarray
    bound: np.ndarray
    t_peak: np.ndarray
    c_worst: np.ndarray
    horizon: float
    dt: float
    inter_sample: str = "rigorous"


def _interval_growth(CuF: np.ndarray, F: np.ndarray, dt: float, step_norm: float = 0.01) -> np.ndarray:
    """Rigorous ``sup_{0 <= s <= dt} ||(Cu F)_i (e^{F s} - I)||`` per row i, shape (..., m).

    On a sub-grid ``s_j = j delta`` with ``||F|| delta <= step_norm``: for s in [s_j, s_j + delta],
    ``e^{F s} - I = (e^{F s_j} - I) + e^{F s_j} (e^{F (s - s_j)} - I)`` and
    ``||e^{F v} - I|| <= e^{||F|| v} - 1``, so the row norm is at most
    ``||(Cu F)_i (e^{F s_j} - I)|| + ||(Cu F)_i e^{F s_j}|| (e^{||F|| delta} - 1)``.

    Parameters
    ----------
    CuF : ndarray, shape (..., m, N)
    F : ndarray, shape (..., N, N)
        Leading axes: one system each, with its own sub-grid (all advanced together).
    """
    from scipy.linalg import expm

    lead, (m, N) = F.shape[:-2], CuF.shape[-2:]
    CuF, F = CuF.reshape(-1, m, N), F.reshape(-1, N, N)
    nF = np.linalg.norm(F, 2, axis=(1, 2))
    n_sub = np.array([max(1, math.ceil(v * dt / step_norm)) for v in nF.tolist()])
    delta = dt / n_sub
    E_step = expm(F * delta[:, None, None])
    grow = np.array([math.expm1(v) for v in (nF * delta).tolist()])
    sup = np.zeros(CuF.shape[:2])
    row = CuF  # (Cu F)_i e^{F s_j}, j = 0 .. n_sub - 1 (the last ends at s = dt)
    for j in range(int(n_sub.max())):
        if j:
            row = row @ E_step
        val = np.linalg.norm(row - CuF, axis=2) + np.linalg.norm(row, axis=2) * grow[:, None]
        sup = np.where((j < n_sub)[:, None], np.maximum(sup, val), sup)
    return sup.reshape(*lead, m)


#: Systems that :func:`step_set_worst_cases` advances together: their 1 s block maps (systems, 1 / dt, N, N)
#: are ~70 MB for the helicopter's N = 23.
STEP_SET_CHUNK = 32


def step_set_worst_case(
    sys: TrackingSystem,
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    dt: float = 1e-3,
    max_horizon: float = 600.0,
) -> StepWorstCase:
    """Exact worst-case command over the step set, from trim (all states zero).

    ``u(t) = H(t) c`` is linear in the step target, so ``max_{c^T R c <= 1} u_i(t) =
    ||R^-1/2 h_i(t)||`` exactly.  The grid is extended in 1 s blocks until a Lyapunov tail
    bound for every later time falls below the peak already found.

    Parameters
    ----------
    R : ndarray, shape (p, p)
        Step set ``c^T R c <= 1``.
    omega : ndarray, shape (p,)
        Reference-model bandwidths, rad/s.
    """
    return step_set_worst_cases([sys], K, L, R, omega, dt, max_horizon)[0]


def step_set_worst_cases(
    systems: Sequence[TrackingSystem],
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    dt: float = 1e-3,
    max_horizon: float = 600.0,
) -> list[StepWorstCase]:
    """:func:`step_set_worst_case` of each system under the same (K, L), STEP_SET_CHUNK systems at a time.

    Each system keeps its own horizon (its blocks stop when its own tail bound does) and its own sub-grid of
    :func:`_interval_growth`; every product is the one-system computation's, so each result is the one
    :func:`step_set_worst_case` gives for that system alone.
    """
    return [
        wc
        for i in range(0, len(systems), STEP_SET_CHUNK)
        for wc in _step_set_chunk(systems[i : i + STEP_SET_CHUNK], K, L, R, omega, dt, max_horizon)
    ]


def _step_set_chunk(
    systems: Sequence[TrackingSystem],
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    dt: float,
    max_horizon: float,
) -> list[StepWorstCase]:
    """:func:`step_set_worst_cases` of at most STEP_SET_CHUNK systems, advanced over the same 1 s blocks.

    A block of ``block = fine * coarse`` steps from ``Z_k`` (``Z' = F Z + G``, ``Z'_0 = G``): the coarse points
    ``Z_{k + a fine} = Phi^fine Z_{k + (a-1) fine} + S_fine`` one after the other, then every step at once,
    ``Z_{k + a fine + c} = Phi^c Z_{k + a fine} + S_c`` and ``Z'_{k + a fine + c} = Phi^c Z'_{k + a fine}``
    (``S_c = sum_{i<c} Phi^i Gam``), as one matrix product per system.
    """
    A_r, B_r, C_r = state_space(omega)
    loops = [closed_loop(s, K, L) for s in systems]
    S, N, p, m = len(loops), loops[0].A.shape[0], omega.size, K.shape[0]
    F = np.array([np.block([[cl.A, cl.B @ C_r], [np.zeros((2 * p, N)), A_r]]) for cl in loops])  # (S, M, M)
    M = F.shape[1]
    G = np.vstack([np.zeros((N, p)), B_r])
    Cu = np.hstack([K, L @ C_r])
    Phi, Gam = (np.array(a) for a in zip(*(zoh(f, G, dt) for f in F), strict=True))
    Rm12 = inverse_sqrt(R)  # R^-1/2 up to an orthogonal factor
    Z_inf = np.array([-np.linalg.solve(f, G) for f in F]) @ Rm12  # in R^-1/2 units, as every Z below
    PL = np.array([cholesky(solve_continuous_lyapunov(f.T, -np.eye(M)), lower=True) for f in F])  # P_L = PL PL^T
    gain_tail = np.array([np.linalg.norm(solve_triangular(c, Cu.T, lower=True).T, axis=1) for c in PL])
    u_inf = np.linalg.norm(Cu @ Z_inf, axis=2)  # (S, m)
    tol = 1e-6 * np.maximum(1.0, np.abs(Cu @ Z_inf).max(axis=(1, 2)))
    CuF = Cu @ F
    E_sup = _interval_growth(CuF, F, dt)  # (S, m)
    block = round(1.0 / dt)
    fine = max(d for d in range(1, math.isqrt(block) + 1) if block % d == 0)
    coarse = block // fine
    Pc = np.empty((S, fine + 1, M, M))  # Phi^c and S_c R^-1/2, c = 0 .. fine
    Sc = np.empty((S, fine + 1, M, p))
    Pc[:, 0], Sc[:, 0] = np.eye(M), 0.0
    for c in range(1, fine + 1):
        Pc[:, c], Sc[:, c] = Phi @ Pc[:, c - 1], Phi @ Sc[:, c - 1] + Gam @ Rm12
    # per c one product of shape (., M) @ (M, coarse p): small enough for BLAS to keep it on one thread, which a
    # shared machine needs (two threads took 4-6x the CPU time on two loaded cores)
    CuP = Cu @ Pc[:, 1:]  # u at the ends of the steps: c = 1 .. fine, (S, fine, m, M)
    CuS = (Cu @ Sc[:, 1:])[:, :, :, None, :]
    Pd = Pc[:, :fine]  # Z' at their left ends: c = 0 .. fine - 1
    CuFP = CuF[:, None] @ Pd
    Pf, Sf = Pc[:, fine], np.concatenate([Sc[:, fine], np.zeros((S, M, p))], axis=2)
    Q = np.concatenate([np.zeros((S, M, p)), np.broadcast_to(G @ Rm12, (S, M, p))], axis=2)  # [Z_k, Z'_k] R^-1/2
    peak, t_peak, curv = np.zeros((S, m)), np.zeros((S, m)), np.zeros((S, m))
    arg_c = np.zeros((S, m, p))

    def time_order(v: np.ndarray) -> np.ndarray:  # (s, fine, m, coarse) -> (s, m, block), step a fine + c
        return v.transpose(0, 2, 3, 1).reshape(v.shape[0], m, block)

    live = np.arange(S)  # the systems whose blocks still run; the arrays above hold their rows only
    out: list[StepWorstCase | None] = [None] * S
    k = 0
    while live.size:
        s = live.size
        Qa = np.empty((s, M, coarse, 2 * p))
        for a in range(coarse):
            Qa[:, :, a] = Q
            Q = Pf @ Q + Sf
        Za, Da = (np.ascontiguousarray(Qa[..., h]).reshape(s, 1, M, coarse * p) for h in (slice(p), slice(p, None)))
        # u, (Cu F) Z' and Z' at every step, (s, fine, ., coarse, p): step k + a fine + c at [:, c, :, a]
        H = (CuP @ Za).reshape(s, fine, m, coarse, p) + CuS
        dd = np.linalg.norm((CuFP @ Da).reshape(s, fine, m, coarse, p), axis=4)
        Yd = (Pd @ Da).reshape(s, fine, M, coarse, p)
        val = time_order(np.linalg.norm(H, axis=4))  # (s, m, block)
        j = np.argmax(val, axis=2)
        best = np.take_along_axis(val, j[..., None], axis=2)[..., 0]
        better = best > peak
        peak = np.where(better, best, peak)
        t_peak = np.where(better, (k + j + 1) * dt, t_peak)
        at = H[np.arange(s)[:, None], j % fine, np.arange(m), j // fine]  # (s, m, p)
        arg_c = np.where(better[..., None], at, arg_c)
        # sup ||h_i''|| over [t_k, t_k + dt]: Z' = F Z + G gives Z'(t_k + s) = e^{F s} Z'_k, hence
        # h_i''(t_k + s) = Cu_i F Z'_k R^-1/2 + Cu_i F (e^{F s} - I) Z'_k R^-1/2.
        curv = np.maximum(curv, _curvature_sup(time_order(dd), E_sup, Yd, curv))
        k += block
        tail = u_inf + gain_tail * np.linalg.norm(np.swapaxes(PL, 1, 2) @ (Q[..., :p] - Z_inf), 2, axis=(1, 2))[:, None]
        done = np.all(tail <= peak + tol[:, None], axis=1) | (k * dt >= max_horizon)
        # Inter-sample, rigorous: ||h(t) - linear interpolation|| <= dt^2 / 8 sup||h''|| on each interval,
        # and the norm of the interpolation is at most the larger end value (<= the grid peak).
        bound = np.maximum(peak + dt * dt / 8.0 * curv, tail)
        c_worst = np.swapaxes(Rm12 @ np.swapaxes(arg_c / np.linalg.norm(arg_c, axis=2, keepdims=True), 1, 2), 1, 2)
        for r in np.nonzero(done)[0]:
            out[live[r]] = StepWorstCase(
                peak=peak[r], bound=bound[r], t_peak=t_peak[r], c_worst=c_worst[r], horizon=k * dt, dt=dt
            )
        keep = ~done
        live = live[keep]
        if live.size < s:
            Q, Z_inf, PL, gain_tail, u_inf, tol, E_sup = (a[keep] for a in (Q, Z_inf, PL, gain_tail, u_inf, tol, E_sup))
            CuP, CuS, Pd, CuFP, Pf, Sf = (a[keep] for a in (CuP, CuS, Pd, CuFP, Pf, Sf))
            peak, t_peak, curv, arg_c = (a[keep] for a in (peak, t_peak, curv, arg_c))
    return out  # type: ignore[return-value]


def _curvature_sup(dd: np.ndarray, E_sup: np.ndarray, Yd: np.ndarray, curv: np.ndarray) -> np.ndarray:
    """``max_k ||dd_ik|| + E_sup_i ||Yd_k||_2`` per system and row, shape (S, m), from the steps that can reach it.

    ``||Yd_k||_2`` (an eigenvalue of its p x p Gram matrix, ~3 us each) is computed only where the bounds
    ``max_j ||Yd_k e_j|| <= ||Yd_k||_2 <= ||Yd_k||_F`` leave the step above both ``curv`` and the block's
    best lower bound; the maximum is that of every step (the same products).

    Parameters
    ----------
    dd : ndarray, shape (S, m, block)
        ``||(Cu F)_i Z'_k R^-1/2||`` at each step k = a fine + c.
    E_sup : ndarray, shape (S, m)
    Yd : ndarray, shape (S, fine, M, coarse, p)
        ``Z'_k R^-1/2`` at step k = a fine + c in ``[:, c, :, a]``.
    curv : ndarray, shape (S, m)
        The maximum so far (earlier blocks).
    """
    S, fine, _, _, p = Yd.shape
    cols = np.square(Yd).sum(axis=2).transpose(0, 2, 1, 3).reshape(S, 1, -1, p)  # squared column norms, time order
    slack = 1.0 + 1e-9  # the bounds a little wide, so that no rounding of them hides the maximising step
    lower = dd + E_sup[:, :, None] * np.sqrt(cols.max(axis=3)) / slack
    upper = dd + E_sup[:, :, None] * np.sqrt(cols.sum(axis=3)) * slack
    floor = np.maximum(curv, lower.max(axis=2))
    sys_i, step = np.nonzero(np.any(upper >= floor[:, :, None], axis=1))
    out = np.zeros_like(curv)
    if sys_i.size:
        Yc = Yd[sys_i, step % fine, :, step // fine]  # (candidates, M, p)
        zd = np.sqrt(np.linalg.eigvalsh(Yc.swapaxes(1, 2) @ Yc)[:, -1])
        np.maximum.at(out, sys_i, dd[sys_i, :, step] + E_sup[sys_i] * zd[:, None])
    return out


def product_set_bound(K: np.ndarray, L: np.ndarray, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Exact ``max |u_i|`` over ``x^T P x <= 1, r^T R r <= 1``: ``||k_i P^-1/2|| + ||l_i R^-1/2||``, shape (m,)."""
    Pc, Rc = cho_factor(P, lower=True), cho_factor(R, lower=True)
    kx = np.linalg.norm(solve_triangular(Pc[0], K.T, lower=True), axis=0)
    lr = np.linalg.norm(solve_triangular(Rc[0], L.T, lower=True), axis=0)
    return kx + lr


def ellipsoid_invariance(cl: ClosedLoop, P: np.ndarray, R: np.ndarray) -> float:
    """Smallest normalised ``lambda_max`` of the S-procedure matrix over its multiplier alpha >= 0.

    ``E(P)`` is invariant for every ``r(t)`` with ``r^T R r <= 1`` if the returned value is
    <= 0: ``[[A^T P + P A + alpha P, P B], [B^T P, -alpha R]] <= 0``.  ``lambda_max`` is convex
    in alpha, so a bounded scalar search finds its minimum.
    """
    scale = np.linalg.norm(P, 2)
    Pn, Rn = P / scale, R

    def lam(log_alpha: float) -> float:
        a = math.exp(log_alpha)
        M = np.block([[cl.A.T @ Pn + Pn @ cl.A + a * Pn, Pn @ cl.B], [cl.B.T @ Pn, -a * Rn / scale]])
        M = (M + M.T) / 2.0
        return float(np.linalg.eigvalsh(M).max()) + M.shape[0] * np.finfo(float).eps * float(np.linalg.norm(M))

    res = minimize_scalar(lam, bounds=(math.log(1e-4), math.log(1e3)), method="bounded", options={"xatol": 1e-6})
    return float(res.fun)


def invariant_set_guarantee(
    cl: ClosedLoop, K: np.ndarray, L: np.ndarray, R: np.ndarray, solver: str = "CLARABEL", iterations: int = 10
) -> dict[str, Any]:
    """Invariant-ellipsoid bound on ``|u_i|`` for *arbitrary* ``r(t)`` with ``r^T R r <= 1``, from trim.

    Analysis SDP in ``Q = P^-1`` for fixed alpha: ``[[He(A Q) + alpha Q, B], [B^T, -alpha R]] <= 0``,
    minimise ``max_i k_i Q k_i^T``; scipy's bounded Brent search on ``log(alpha)``.  Then every trajectory
    from trim stays in E(Q^-1) and ``|u_i| <= sqrt(k_i Q k_i^T) + ||l_i R^-1/2||``.  The system is
    linear, so for references in ``rho E(R)`` the bound scales by rho: ``reference_scale`` is
    the largest rho for which the bound is <= 1.
    """
    import cvxpy as cp

    N = cl.A.shape[0]
    Q = cp.Variable((N, N), symmetric=True)
    mu = cp.Variable()
    alpha = cp.Parameter(nonneg=True)
    AQ = cl.A @ Q
    M = cp.bmat([[AQ + AQ.T + alpha * Q, cl.B], [cl.B.T, -alpha * R]])
    cons = [(M + M.T) / 2 << -INVARIANCE_MARGIN * np.eye(M.shape[0]), Q >> INVARIANCE_MARGIN * np.eye(N)]
    cons += [K[i : i + 1, :] @ Q @ K[i : i + 1, :].T <= mu for i in range(K.shape[0])]
    prob = cp.Problem(cp.Minimize(mu), cons)
    best: dict[str, Any] = {"Q": None}

    def f(log_alpha: float) -> float:
        alpha.value = math.exp(log_alpha)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=solver)
            except cp.error.SolverError:
                return math.inf
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or Q.value is None:
            return math.inf
        val = float(mu.value)
        if best["Q"] is None or val < best["mu"]:
            best.update(Q=(Q.value + Q.value.T) / 2.0, mu=val, alpha=alpha.value)
        return val

    minimize_scalar(
        lambda x: min(f(x), 1e30),
        bounds=(math.log(1e-3), math.log(1e2)),
        method="bounded",
        options={"maxiter": iterations, "xatol": 0.05},
    )
    if best["Q"] is None:
        return {"holds": False, "reason": "no invariant ellipsoid found", "bound": None, "reference_scale": 0.0}
    # Re-check the ellipsoid found, independently of the solver's tolerance.
    P = np.linalg.inv(best["Q"])
    if not ellipsoid_invariance(cl, P, R) < 0.0:
        return {
            "holds": False,
            "reason": "solver ellipsoid fails the invariance re-check",
            "bound": None,
            "reference_scale": 0.0,
        }
    bound = product_set_bound(K, L, P, R)
    return {
        "holds": bool(bound.max() <= 1.0),
        "reason": "",
        "bound": bound.tolist(),
        "reference_scale": float(1.0 / bound.max()),
        "alpha": float(best["alpha"]),
    }


def failed_checks(checks: dict[str, dict[str, Any]]) -> list[str]:
    """Name each failed check ``{passed, value, limit[, vertex]}`` with its value, limit and (robust) worst vertex."""
    return [
        f"{name} ({v['value']:.6g} vs limit {v['limit']:.6g}" + (f" at {v['vertex']})" if "vertex" in v else ")")
        for name, v in checks.items()
        if not v["passed"]
    ]


def certify(
    sys: TrackingSystem,
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    gamma: float | None = None,
    P: np.ndarray | None = None,
    R_invariant: np.ndarray | None = None,
    arbitrary_references: bool = True,
) -> dict[str, Any]:
    """All certificates as a JSON-ready mapping.

    Parameters
    ----------
    R : ndarray, shape (p, p)
        The reference set of the saturation claim (eq. 7).
    omega : ndarray, shape (p,)
        Reference-model bandwidths, rad/s.
    gamma : float, optional
        The SDP's gamma, compared with the H-infinity norm.
    P : ndarray, shape (n+p, n+p), optional
        The SDP's Lyapunov matrix, whose ellipsoid (eq. 8) is checked.
    R_invariant : ndarray, optional
        Reference set for the E(P) checks (default R; the certified mode's scaled set).
    arbitrary_references : bool
        Run the analysis SDP of :func:`invariant_set_guarantee` (a few seconds).
    """
    cl = closed_loop(sys, K, L)
    ev = np.linalg.eigvals(cl.A)
    m = K.shape[0]
    if ev.real.max() < 0.0:
        hinf, w_h = hinf_norm(cl, HINF_RTOL)
        sweep, w_s = sweep_norm(cl)
        step = step_set_worst_case(sys, K, L, R, omega)
    else:  # no finite norm, no bounded response: every bound is infinite
        hinf, w_h, sweep, w_s = math.inf, math.nan, math.inf, math.nan
        inf, nan = np.full(m, math.inf), np.full(m, math.nan)
        step = StepWorstCase(inf, inf, nan, np.full((m, omega.size), math.nan), 0.0, 0.0, "none: unstable loop")
    out: dict[str, Any] = {
        "hurwitz": bool(ev.real.max() < 0.0),
        "max_real_eig": float(ev.real.max()),
        "decay_rate": float(-ev.real.max()),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in sorted(ev, key=lambda e: (e.real, e.imag))],
        "hinf_norm": hinf,
        "hinf_omega": w_h,
        "hinf_sweep": sweep,
        "hinf_sweep_omega": w_s,
        "gamma_is_upper_bound": None if gamma is None else bool(hinf * (1.0 + 2.0 * HINF_RTOL) <= gamma),
        "step_set_peak": step.peak.tolist(),
        "step_set_bound": step.bound.tolist(),
        "step_set_t_peak": step.t_peak.tolist(),
        "step_set_worst_target": step.c_worst.tolist(),
        "step_set_horizon_s": step.horizon,
        "step_set_inter_sample": step.inter_sample,
        "step_set_saturation_free": bool(step.bound.max() <= 1.0),
    }
    if P is not None:
        Ri = R if R_invariant is None else R_invariant
        bound = product_set_bound(K, L, P, Ri)
        out["ellipsoid_bound"] = bound.tolist()
        out["ellipsoid_norm_bound"] = float(
            np.linalg.norm(K @ inverse_sqrt(P), 2) + np.linalg.norm(L @ inverse_sqrt(Ri), 2)
        )
        out["ellipsoid_invariance_margin"] = ellipsoid_invariance(cl, P, Ri)
        out["ellipsoid_invariant"] = bool(out["ellipsoid_invariance_margin"] < 0.0)
    if arbitrary_references:
        out["arbitrary_reference"] = invariant_set_guarantee(cl, K, L, R)
    return out
