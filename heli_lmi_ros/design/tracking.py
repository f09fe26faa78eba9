"""Tracking design: certified gains ``u = K x_a + L r`` (eq. 4) judged by how closely they follow the reference.

Three stages, all in the paper's LMI framework and controller structure:

1. **K by an LMI.**  H2 state feedback with a prescribed decay rate on the augmented plant
   (eq. 2-3), in the congruence variables ``X = P^-1``, ``W = K X`` of eq. 20-22::

       min trace(C_t' X C_t'^T) + q^2 trace(C_xi X C_xi^T) + trace(Y)
       s.t. He((A_a + alpha I) X + B2 W) + B_w B_w^T < 0      (decay rate >= alpha, D-stability)
            [[Y, w_u W], [w_u W^T, X]] >= 0,  X > 0,  K = W X^-1

   with ``B_w = B1 R^-1/2`` (an error integral seeded along each axis of E(R)),
   ``C_t' = R^1/2 [C_t 0]``, ``C_xi = R^1/2 [0 I]``: the H2 cost of
   ``z = [R^1/2 x_t; q R^1/2 xi; w_u u]`` weighted by ``e^{2 alpha t}``.  An optional conic-sector
   LMI adds a damping bound.
2. **L by a convex program for that K.**  From trim, a step target c through the reference
   models gives ``x_a(t) = sum_j c_j (P_j(t) + Q_j(t) L[:, j])``: affine in L.  Hence the tracking
   error ``e(t) = r(t) - x_t(t) = E(t; L) c`` and the command ``u(t) = H(t; L) c`` are affine in L,
   and over the step set ``c^T R c <= 1`` the exact worst ``|u_i(t)|`` is ``||h_i(t; L) R^-1/2||``
   (the certificate of :func:`certify.step_set_worst_case`).  The program is

       min_L  int_0^T ||R^1/2 E(t; L) R^-1/2||_F^2 dt   s.t.  ||h_i(t_k; L) R^-1/2|| <= u_max

   a convex quadratic (the ellipsoid average of ``int ||e||^2`` in R-normalised units, the trace
   of a Gramian) under second-order-cone constraints on a time grid, solved by Clarabel.
3. **A 1-D search** on the integral weight q of stage 1: the tracking cost falls and the worst
   command rises with q, so Brent's method on log q finds the q whose least-squares L just
   reaches u_max; stage 2 then enforces u_max, and the gains use the authority they are allowed.
   With ``weight_search: per_channel`` each channel's q_j is then searched in turn (one integral weight
   per tracked channel: ``diag(q) R^1/2 xi`` in z), each minimising the stage-2 cost.

The grid constraint is checked against the rigorous bound of :func:`certify.step_set_worst_case`;
``u_max`` is lowered by the observed grid-to-rigorous ratio until the bound is <= ``authority_margin``.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.linalg import cholesky, expm, solve_discrete_are
from scipy.optimize import brentq, minimize_scalar

from heli_lmi_ros.certify.continuous import closed_loop, hinf_norm
from heli_lmi_ros.certify.vertices import most_violated, step_sets_at, vertex_solver_options
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.linalg import inverse_sqrt, spd_inverse, sym, zoh
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.design.hinf import LMI_MARGIN, unstabilisable_modes
from heli_lmi_ros.design.result import Status, SynthesisResult


@dataclass(frozen=True)
class TrackingConfig:
    """Settings of the tracking design.

    Attributes
    ----------
    authority_margin : float
        Target of the exact step-set worst ``|u_i|`` (in (0, 1]).
    decay_rate : float
        alpha of the pole-region LMI, 1/s: every closed-loop pole has ``Re <= -alpha``.
    min_damping : float
        cos t of the conic sector: every pole has damping ratio >= this.
    control_weight : float
        w_u in z of stage 1.
    integral_range : (float, float)
        Search interval of the integral weight q of stage 1.
    horizon : float
        Length of the stage-2 response grid, s.
    dt : float
        Stage-2 grid step, s.
    initial_weight : float
        Start of the stage-3 search.
    search_xtol : float
        Tolerance of the stage-3 root search on log q.
    search_ftol : float
        The search stops once the least-squares peak is within this fraction of its target.
    weight_search : str
        ``"scalar"``: one q for every channel (stage 3 as above).  ``"per_channel"``: then one bounded
        1-D minimisation of the stage-2 cost on each log q_j in turn.  Nominal design only (settings
        refuse it with ``design: robust``): with the vertices' common X a stage-1 solve takes 4-10 s, and
        with a nominal stage 1 the +-20 % set's vertex loops had no common Lyapunov matrix.
    solver : str
        cvxpy solver of both convex stages.
    lags : tuple of int
        Feedforward taps of a sampled design, samples: ``u = K x_a + sum_j L_j r_{k - lags[j]}``
        (``(0,)``: the paper's ``L r``).
    stage1_cuts : bool
        Robust design: stage 1 carries the LMIs of the vertices that bind only, added in rounds until every
        vertex passes its numpy re-check (:class:`StateFeedbackLMI`).  Off by default: on the packaged
        64-vertex set most vertices bind (52 within 1e-4 of the margin), and the rounds cost more than the all-vertex
        SDP (doc/robust.md).
    stage2_cuts : bool
        Robust design: stage 2 carries the authority cones of the systems that bind only (:class:`ConeSet`).
        False: every vertex's cones from the start.  Either way the same optimum within solver tolerance.
    """

    authority_margin: float = 0.8
    decay_rate: float = 1.0
    min_damping: float = 0.0
    control_weight: float = 1.0
    integral_range: tuple[float, float] = (1.0, 1000.0)
    horizon: float = 12.0
    dt: float = 0.02
    initial_weight: float = 50.0
    search_xtol: float = 0.1
    search_ftol: float = 0.01
    weight_search: str = "scalar"
    solver: str = "CLARABEL"
    lags: tuple[int, ...] = (0,)
    stage1_cuts: bool = False
    stage2_cuts: bool = True


def vertex_lmis(A_a: Any, B2: Any, X: Any, W: Any, Bw: np.ndarray, cfg: TrackingConfig, block: Any) -> list[Any]:
    """Left-hand sides of the stage-1 LMIs at plant ``(A_a, B2)`` (each must be < 0); X, W cvxpy or numpy.

    ``He((A_a + alpha I) X + B2 W) + B_w B_w^T`` (decay rate alpha) and, with ``min_damping`` > 0, the
    conic sector ``[[s He(M), c (M - M^T)], [c (M^T - M), s He(M)]]``, ``M = A_a X + B2 W``;
    ``block`` is ``cvxpy.bmat`` or ``numpy.block``.  numpy ``A_a``, ``B2`` may carry leading batch axes
    (one system per index), so that every vertex is re-checked at once.
    """

    def tr(M: Any) -> Any:  # the transpose of each matrix of a stack (cvxpy expressions are 2-D)
        return M.T if M.ndim == 2 else np.swapaxes(M, -1, -2)

    M = (A_a + cfg.decay_rate * np.eye(A_a.shape[-1])) @ X + B2 @ W
    out = [M + tr(M) + Bw @ Bw.T]
    if cfg.min_damping > 0.0:
        M0 = A_a @ X + B2 @ W
        s, c = math.sqrt(1.0 - cfg.min_damping**2), cfg.min_damping
        out.append(block([[s * (M0 + tr(M0)), c * (M0 - tr(M0))], [c * (tr(M0) - M0), s * (M0 + tr(M0))]]))
    return out


def lmi_eigs(
    A_a: np.ndarray, B2: np.ndarray, X: np.ndarray, K: np.ndarray, Bw: np.ndarray, cfg: TrackingConfig
) -> np.ndarray:
    """Largest eigenvalue of the stage-1 LMIs (:func:`vertex_lmis`) at ``W = K X``, per plant: shape (S,).

    ``A_a`` (S, N, N) and ``B2`` (S, N, m) stack the plants; all values negative, with X > 0, prove the
    decay rate alpha (and the damping sector) for every plant with the one X (the congruence of eq. 20-22).
    """
    lmis = vertex_lmis(A_a, B2, X, K @ X, Bw, cfg, np.block)
    return np.max([np.linalg.eigvalsh(sym_stack(M))[:, -1] for M in lmis], axis=0)


def sym_stack(M: np.ndarray) -> np.ndarray:
    """Symmetric part of each matrix of a stack (..., N, N)."""
    return (M + np.swapaxes(M, -1, -2)) / 2.0


#: Decision variables of the vertex SDP mixed together by one orthonormal transform (:func:`mixed_basis`).
MIX_BLOCK = 8
#: Share of the stage-1 dual mass whose vertices make the weight search's predictor SDP (:func:`_authority_weight`).
PREDICTOR_DUAL_SHARE = 0.9
#: Clarabel's settings for the stage-1 SDPs over two or more plants.  With its defaults (step fraction 0.99,
#: tolerances 1e-8) the 256-vertex SDP at q = 50 takes 40 iterations and ends AlmostSolved (its last step is 0);
#: with these 30, Solved, K within 2.4e-4 of the default's.  A point counts only once every vertex's LMI is
#: re-checked at it in numpy (the cutting plane's re-check, the vertex certificates).
VERTEX_CLARABEL = {"max_step_fraction": 0.95, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7}


def mixed_basis(N: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X, W, Y of stage 1 for each column of the orthonormal map ``[svec X; vec W; svec Y] = T z``.

    T is block diagonal, each block of MIX_BLOCK consecutive entries an orthonormal DCT-II matrix (svec: the
    upper triangle, row by row, unweighted), so z parametrises the same SDP.  Why: the KKT system of Clarabel
    couples each vertex's dense cone block to the variables the cone holds, and its fill-reducing ordering
    (minimum degree) eliminates every cone before the shared variables only if no shared variable has a lower
    degree than a cone row.  In the plain variables many entries of X and W appear once in each vertex LMI (the
    sparse helicopter model: an entry of W only through one nonzero of B2); they are eliminated first and join
    every vertex's cone into one front: on the 64-vertex set 6.5 M nonzeros in the factor instead of 1.5 M,
    and ~9x the time a solve.  A column of T holds MIX_BLOCK entries, each in at least one entry of every vertex
    LMI (the alpha I term holds every entry of X, a nonzero column of B2 every entry of W), so the column appears
    several times in each (at least 4 on the packaged model, where entries of W share the rows of B2).

    Returns
    -------
    X : ndarray, shape (n, N, N)
    W : ndarray, shape (n, m, N)
    Y : ndarray, shape (n, m, m)
        ``n = N (N + 1) / 2 + m N + m (m + 1) / 2``; each symmetric.
    """
    from scipy.fft import dct
    from scipy.linalg import block_diag

    def unsvec(v: np.ndarray, k: int) -> np.ndarray:  # (n, k(k+1)/2) -> (n, k, k) symmetric
        out = np.zeros((v.shape[0], k, k))
        i, j = np.triu_indices(k)
        out[:, i, j] = v
        out[:, j, i] = v
        return out

    sizes = np.cumsum([N * (N + 1) // 2, m * N])
    n = sizes[-1] + m * (m + 1) // 2
    T = block_diag(*[dct(np.eye(min(MIX_BLOCK, n - k)), norm="ortho", axis=0) for k in range(0, n, MIX_BLOCK)])
    cols = T.T  # column k of T, as a row
    W = cols[:, sizes[0] : sizes[1]].reshape(n, N, m).swapaxes(1, 2)  # vec W is column-major
    return unsvec(cols[:, : sizes[0]], N), W, unsvec(cols[:, sizes[1] :], m)


class StateFeedbackLMI:
    """Stage 1, with the integral weight q as a cvxpy Parameter (the search only re-solves).

    ``He((A_a + alpha I) X + B2 W) + B_w B_w^T < 0`` and ``[[Y, C_z X + D_z W], [., X]] > 0``:
    the H2 cost of the alpha-shifted loop (a bound on ``int e^{2 alpha t} ||z||^2`` for the axis
    impulses), which also proves the decay rate alpha (Anderson-Moore prescribed degree of
    stability).  A conic-sector LMI (Chilali-Gahinet) adds damping >= ``min_damping`` if > 0.

    With ``vertices`` the LMIs hold at every vertex system for one common X, W.  They are affine in
    (A_a, B2), so they then hold on the vertices' convex hull (quadratic stability with rate alpha),
    and the cost bounds the H2 cost at every vertex (a guaranteed cost over the polytope).

    **Cutting plane** (``cfg.stage1_cuts``): the SDP carries the LMIs of the nominal model and of the
    *active* vertices only (none at first).  After each solve every vertex's LMI is re-checked in numpy at
    the returned X, W = K X (:func:`lmi_eigs`); the CUTS_PER_ROUND most violated vertices (largest eigenvalue
    above ``-LMI_MARGIN / 2``) join the active set and the SDP is solved again, until no vertex is violated.
    Not all violated ones at once: the nominal LMI is tight at the nominal optimum and ``lambda_max`` is
    convex in the plant, so the nominal X violates nearly every vertex (all 64 of the packaged set).
    The active set's SDP is a relaxation of the all-vertex one, so a point of it that meets every vertex's
    LMI is also optimal for the all-vertex SDP; the decay-rate proof is the numpy re-check at every vertex.
    The active set persists across solves (the weight search), and ``rounds`` records every round.
    """

    def __init__(
        self, sys: TrackingSystem, R: np.ndarray, cfg: TrackingConfig, vertices: Sequence[TrackingSystem] = ()
    ) -> None:
        N, n, p = sys.A_a.shape[0], sys.n, sys.p
        self.cfg, self.sys, self.R = cfg, sys, R
        self.Rh = cholesky(R, lower=False)  # R^1/2 up to an orthogonal factor
        self.Bw = sys.B1 @ inverse_sqrt(R)  # B1 and C_t do not depend on the plant: one Bw for all
        self.Ct = self.Rh @ np.hstack([sys.C_t, np.zeros((p, p))])
        self.Ci = self.Rh @ np.hstack([np.zeros((p, n)), np.eye(p)])
        self.vertices = list(vertices)
        self.A_v = np.array([v.A_a for v in vertices]).reshape(-1, N, N)
        self.B_v = np.array([v.B2 for v in vertices]).reshape(-1, N, sys.m)
        cut = cfg.stage1_cuts and len(self.vertices) > 1
        self.active: list[int] = [] if cut else list(range(len(self.vertices)))
        self.rounds: list[dict[str, Any]] = []
        self.options = vertex_solver_options(cfg.solver) if self.vertices else {}
        self._build()

    def _build(self) -> None:
        """(Re)build the SDP over the nominal model (cutting plane, or no vertices) and the active vertices."""
        import cvxpy as cp

        sys, cfg = self.sys, self.cfg
        N, p, m = sys.A_a.shape[0], sys.p, sys.m
        self.q2 = cp.Parameter(p, nonneg=True)  # q_j^2 per tracked channel
        nominal = [] if len(self.active) == len(self.vertices) > 0 else [(sys.A_a, sys.B2)]
        plants = nominal + [(self.A_v[i], self.B_v[i]) for i in self.active]
        labels = [-1] * len(nominal) + list(self.active)  # the vertex of each plant (-1: the nominal model)
        if len(plants) > 1:  # mixed variables (mixed_basis: cones that share them), each LMI one coefficient matrix
            Xb, Wb, Yb = mixed_basis(N, m)
            z = cp.Variable(Xb.shape[0])

            def linear(basis: np.ndarray) -> Any:  # the expression sum_k z_k basis[k], shape basis.shape[1:]
                return cp.reshape(basis.reshape(basis.shape[0], -1).T @ z, basis.shape[1:], order="C")

            X, W, Y = linear(Xb), linear(Wb), linear(Yb)
            A, B = np.array([a for a, _ in plants]), np.array([b for _, b in plants])
            # one batched cone constraint per kind of LMI (cvxpy compiles it 4-6x faster than one per plant); the
            # constant part (B_w B_w^T) apart, so that the coefficients keep their zeros
            lin = vertex_lmis(A[:, None], B[:, None], Xb, Wb, np.zeros_like(self.Bw), cfg, np.block)
            const = vertex_lmis(A, B, np.zeros((N, N)), np.zeros((m, N)), self.Bw, cfg, np.block)
            lmis = [linear(np.moveaxis(M, 1, 0)) + M0 for M, M0 in zip(lin, const, strict=True)]
        else:
            X, W, Y = cp.Variable((N, N), symmetric=True), cp.Variable((m, N)), cp.Variable((m, m), symmetric=True)
            lmis = [sym(M) for M in vertex_lmis(*plants[0], X, W, self.Bw, cfg, cp.bmat)]
        self.lmi_vertex = np.array(labels)  # the vertex of each plant (-1: the nominal model): each LMI's batch axis
        # cvxpy's C++ backend has no 3-D reshape
        self.solve_options = {**self.options, "canon_backend": "SCIPY"} if len(plants) > 1 else self.options
        if len(plants) > 1 and cfg.solver == "CLARABEL":
            self.solve_options.update(VERTEX_CLARABEL)
        self.X, self.W = X, W
        # trace(C_z X C_z^T) + trace(Y), Y >= w_u^2 W X^-1 W^T: z = [R^1/2 x_t; diag(q) R^1/2 xi; w_u u]
        Zu = cfg.control_weight * W
        cons = [X >> LMI_MARGIN * np.eye(N), sym(cp.bmat([[Y, Zu], [Zu.T, X]])) >> 0]
        self.lmi_cons = [M << -LMI_MARGIN * np.eye(M.shape[-1]) for M in lmis]  # He(.): symmetric as built, or sym
        cons += self.lmi_cons
        cost = cp.trace(self.Ct @ X @ self.Ct.T) + self.q2 @ cp.diag(self.Ci @ X @ self.Ci.T) + cp.trace(Y)
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def binding_vertices(self, share: float = PREDICTOR_DUAL_SHARE) -> list[int]:
        """Return the fewest vertices whose LMIs carry ``share`` of the last solve's dual mass, the largest first.

        The mass of a vertex is the Frobenius norm of its LMIs' dual matrices (their Lagrange multipliers): the
        vertices the optimum leans on.  Empty before a solve or without vertices.
        """
        mass = np.zeros(len(self.vertices))
        vertex = self.lmi_vertex >= 0
        for con in self.lmi_cons:
            if con.dual_value is not None:
                dual = np.reshape(con.dual_value, (len(self.lmi_vertex), *con.shape[-2:]))  # one plant: 2-D
                np.add.at(mass, self.lmi_vertex[vertex], np.linalg.norm(dual, axis=(1, 2))[vertex])
        if not mass.any():
            return []
        order = np.argsort(-mass, kind="stable")
        count = int(np.searchsorted(np.cumsum(mass[order]), share * mass.sum())) + 1
        return [int(i) for i in order[:count]]

    def solve(self, q: float | np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """K (m, n+p) and X (n+p, n+p) at integral weight q (one, or one per channel: shape (p,)).

        Returns (None, None, solver status) when the SDP gives no usable point.  With a cutting plane,
        the rounds until every vertex's LMI holds at the returned point (class docstring).
        """
        while True:
            K, X, status = self._solve_once(q)
            if K is None or len(self.active) == len(self.vertices):
                return K, X, status
            eigs = lmi_eigs(self.A_v, self.B_v, X, K, self.Bw, self.cfg)
            added = most_violated(eigs + LMI_MARGIN / 2.0, self.active)
            self.rounds.append(
                {
                    "q": [float(v) for v in np.atleast_1d(q)],
                    "active": len(self.active),
                    "worst_lmi_eig": float(eigs.max()),
                    "added": added,
                }
            )
            if not added:
                return K, X, status
            self.active += added
            self._build()

    def _solve_once(self, q: float | np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """One solve of the current SDP at integral weight(s) q."""
        import cvxpy as cp

        self.q2.value = np.broadcast_to(np.square(q), self.q2.shape).copy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.problem.solve(solver=self.cfg.solver, **self.solve_options)
            except cp.error.SolverError as exc:
                return None, None, f"solver_error: {str(exc).splitlines()[0]}"
        status = str(self.problem.status)
        if self.X.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return None, None, status
        X = (self.X.value + self.X.value.T) / 2.0
        if np.linalg.eigvalsh(X).min() <= 0.0:
            return None, None, f"{status} but X is not positive definite"
        return self.W.value @ spd_inverse(X), X, status


class SampledStateFeedback:
    """Stage 1 on a sampled design model (``sys.Ts > 0``): the same cost and decay rate, by its Riccati equation.

    ``sum_k Ts rho^-2k ||z_k||^2`` with ``z = [R^1/2 x_t; diag(q) R^1/2 xi; w_u u]`` and ``rho = e^{-alpha Ts}``
    (the sampled counterpart of the e^{2 alpha t}-weighted energy of stage 1) is minimised over every
    initial state by the LQR of ``(A_a / rho, B2 / rho)`` (scipy's discrete ARE), which is also the optimum of
    the H2 LMI for one model; the closed loop then has spectral radius < rho.  Servo and delay states carry no
    weight: they are stable (detectable) and the controller knows them.
    """

    def __init__(self, sys: TrackingSystem, R: np.ndarray, cfg: TrackingConfig) -> None:
        n, p = sys.n, sys.p
        rho = math.exp(-cfg.decay_rate * sys.Ts)
        Rh = cholesky(R, lower=False)
        self.Ct = Rh @ np.hstack([sys.C_t, np.zeros((p, p))])
        self.Ci = Rh @ np.hstack([np.zeros((p, n)), np.eye(p)])
        self.A, self.B, self.Ts = sys.A_a / rho, sys.B2 / rho, sys.Ts
        self.Ru = sys.Ts * np.diag(np.broadcast_to(np.square(cfg.control_weight), (sys.m,)))

    def solve(self, q: float | np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """K (m, N) and the Riccati solution P (N, N) at integral weight(s) q; (None, None, reason) on failure."""
        Cz = np.vstack([self.Ct, np.broadcast_to(q, (self.Ci.shape[0],))[:, None] * self.Ci])
        try:
            P = solve_discrete_are(self.A, self.B, self.Ts * Cz.T @ Cz, self.Ru)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return None, None, f"riccati_failed: {exc}"
        K = -np.linalg.solve(self.Ru + self.B.T @ P @ self.B, self.B.T @ P @ self.A)
        return K, P, "riccati"


@dataclass(frozen=True)
class StepBasis:
    """Responses from trim to a unit step target on each channel, for a fixed K, on a time grid.

    With ``x_a(t) = sum_j c_j (P[:, :, j] + Q[:, :, :, j] L[:, j])`` (affine in L).

    Attributes
    ----------
    t : ndarray, shape (T,)
        Grid, s (t[0] = dt).
    g : ndarray, shape (T, p)
        Unit step responses of the reference models.
    P : ndarray, shape (T, N, p)
        ``x_a`` for a unit step on channel j with L = 0.
    Q : ndarray, shape (T, N, m, p)
        ``d x_a / d L[i, j]`` for a unit step on channel j.
    """

    t: np.ndarray
    g: np.ndarray
    P: np.ndarray
    Q: np.ndarray


def step_basis(sys: TrackingSystem, K: np.ndarray, omega: np.ndarray, horizon: float, dt: float) -> StepBasis:
    """Exact (ZOH of the joint plant + reference-model system) responses of :class:`StepBasis`.

    A sampled model (``sys.Ts > 0``) gives its responses at its own samples (``dt`` is then unused).
    """
    if sys.Ts > 0.0:
        return _sampled_step_basis(sys, K, omega, horizon)
    F = sys.A_a + sys.B2 @ K  # eq. 5
    N, m, p = F.shape[0], sys.m, sys.p
    A_r, B_r, C_r = state_space(omega)
    steps = round(horizon / dt)
    P = np.empty((steps, N, p))
    Q = np.empty((steps, N, m, p))
    g = np.empty((steps, p))
    # Per channel j: state [vec(x_a columns); r_j state], the columns driven by b_k r_j(t), b in [B1 e_j, B2].
    for j in range(p):
        b = np.hstack([sys.B1[:, j : j + 1], sys.B2])  # (N, 1+m)
        k = b.shape[1]
        Arj, Brj, Crj = A_r[2 * j : 2 * j + 2, 2 * j : 2 * j + 2], B_r[2 * j : 2 * j + 2, j], C_r[j, 2 * j : 2 * j + 2]
        big = np.zeros((N * k + 3, N * k + 3))
        big[: N * k, : N * k] = np.kron(np.eye(k), F)
        big[: N * k, N * k : N * k + 2] = np.outer(b.T.reshape(-1), Crj)
        big[N * k : N * k + 2, N * k : N * k + 2] = Arj
        big[N * k : N * k + 2, -1] = Brj  # constant unit input carried as a state
        Phi = expm(big * dt)
        z = np.zeros(N * k + 3)
        z[-1] = 1.0
        traj = np.empty((steps, N * k + 3))
        for s in range(steps):
            z = Phi @ z
            traj[s] = z
        cols = traj[:, : N * k].reshape(steps, k, N)
        P[:, :, j] = cols[:, 0, :]
        Q[:, :, :, j] = cols[:, 1:, :].transpose(0, 2, 1)
        g[:, j] = traj[:, N * k : N * k + 2] @ Crj
    return StepBasis(t=dt * np.arange(1, steps + 1), g=g, P=P, Q=Q)


def _sampled_step_basis(sys: TrackingSystem, K: np.ndarray, omega: np.ndarray, horizon: float) -> StepBasis:
    """:class:`StepBasis` of a sampled model at its samples k = 1 .. T, as the controller runs.

    The reference model is sampled exactly (as :class:`heli_lmi_ros.core.reference.ReferenceModel`), ``r_k`` is its
    output before the step at k, and ``x_a,k+1 = (A_a + B2 K) x_a,k + (B1 + B2 L) r_k``.
    """
    F = sys.A_a + sys.B2 @ K
    N, m, p = F.shape[0], sys.m, sys.p
    A_r, B_r, C_r = state_space(omega)
    Phi_r, Gam_r = zoh(A_r, B_r, sys.Ts)
    steps = round(horizon / sys.Ts)
    g = np.empty((steps + 1, p))
    xr = np.zeros_like(Gam_r)  # column j: the reference state of a unit step on channel j
    for k in range(steps + 1):
        g[k] = np.diag(C_r @ xr)
        xr = Phi_r @ xr + Gam_r
    # columns (j, c): channel j's reference through B1 e_j (c = 0) or through B2 (c = 1..m)
    b = np.concatenate([sys.B1[:, :, None], np.repeat(sys.B2[:, None, :], p, axis=1)], axis=2).reshape(N, -1)
    Z = np.zeros_like(b)
    traj = np.empty((steps, N, p, 1 + m))
    for k in range(steps):
        Z = F @ Z + b * np.repeat(g[k], 1 + m)
        traj[k] = Z.reshape(N, p, 1 + m)
    P = traj[..., 0]
    Q = traj[..., 1:].transpose(0, 1, 3, 2)
    return StepBasis(t=sys.Ts * np.arange(1, steps + 1), g=g[1:], P=P, Q=Q)


def affine_maps(
    sys: TrackingSystem, K: np.ndarray, basis: StepBasis, R: np.ndarray, lags: Sequence[int] = (0,)
) -> dict[str, np.ndarray]:
    """Return the step responses as affine maps of ``l = vec(L)`` (column-major, length m p J).

    ``L = [L_0 L_1 ... L_J-1]`` (m, p J): the feedforward ``sum_j L_j r_{k - lags[j]}`` of a sampled design
    (``lags`` in samples; the paper's ``L r`` is ``lags = (0,)``).  A tap's responses are those of the first
    tap delayed by its lag, since the reference history is zero before the step.

    Returns
    -------
    dict with
        ``Ge, he`` : shapes (T p p, m p J), (T p p): ``dt^1/2 vec(R^1/2 E(t) R^-1/2)`` stacked over t,
        so the stage-2 cost is ``||Ge l + he||^2``;
        ``Gh, hh`` : shapes (T m p, m p J), (T m p): rows ``h_i(t) R^-1/2`` of ``H(t) R^-1/2`` (t, i major),
        whose norms are the exact step-set worst ``|u_i(t)|``;
        ``p`` : the number of references.
    """
    T, _, p = basis.P.shape
    m, J = sys.m, len(lags)
    dt = float(basis.t[1] - basis.t[0])
    Cx = np.hstack([sys.C_t, np.zeros((p, p))])
    Rh = cholesky(R, lower=False)
    Rm12 = inverse_sqrt(R)
    # E(t)[:, j] = e_j g_j - Cx (P_j + Q_j L[:, j]);  H(t)[:, j] = K P_j + (K Q_j + g_j I) L[:, j]
    E0 = np.einsum("tj,kj->tkj", basis.g, np.eye(p)) - np.einsum("kn,tnj->tkj", Cx, basis.P)  # (T, p, p)
    H0 = np.einsum("in,tnj->tij", K, basis.P)  # (T, m, p)
    # d E / d l with l[(c p + j) m + i] = L_c[i, j]: block-diagonal over the columns j of each tap c.
    dE_full = np.zeros((T, p, p, m * p * J))
    dH_full = np.zeros((T, m, p, m * p * J))
    for c, lag in enumerate(lags):
        Q, g = np.zeros_like(basis.Q), np.zeros_like(basis.g)
        Q[lag:], g[lag:] = basis.Q[: T - lag], basis.g[: T - lag]
        dE = -np.einsum("kn,tnij->tkij", Cx, Q)  # (T, p, m, p): d E[:, j] / d L_c[i, j]
        dH = np.einsum("kn,tnij->tkij", K, Q) + np.einsum("tj,ki->tkij", g, np.eye(m))
        for j in range(p):
            cols = slice((c * p + j) * m, (c * p + j + 1) * m)
            dE_full[:, :, j, cols] = dE[:, :, :, j]
            dH_full[:, :, j, cols] = dH[:, :, :, j]
    s = math.sqrt(dt)
    Ge = s * np.einsum("ak,tkjl,jb->tabl", Rh, dE_full, Rm12, optimize=True).reshape(T * p * p, m * p * J)
    he = s * np.einsum("ak,tkj,jb->tab", Rh, E0, Rm12, optimize=True).reshape(-1)
    Gh = np.einsum("tijl,jb->tibl", dH_full, Rm12, optimize=True).reshape(T * m * p, m * p * J)
    hh = np.einsum("tij,jb->tib", H0, Rm12).reshape(-1)
    return {"Ge": Ge, "he": he, "Gh": Gh, "hh": hh, "p": p}


def stacked_maps(
    systems: Sequence[TrackingSystem], K: np.ndarray, R: np.ndarray, omega: np.ndarray, cfg: TrackingConfig
) -> dict[str, np.ndarray]:
    """:func:`affine_maps` for stage 2 over several systems: the cost of ``systems[0]``, the cone rows of all.

    ``Gh``, ``hh`` stack every system's rows (shape (S T m p, m p), (S T m p)), so the authority constraint
    holds for each system's own response to the same (K, L).
    """
    return merge_maps([affine_maps(s, K, step_basis(s, K, omega, cfg.horizon, cfg.dt), R, cfg.lags) for s in systems])


def merge_maps(maps: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack :func:`affine_maps` of several systems: the cost of the first, the cone rows of all."""
    return {**maps[0], "Gh": np.concatenate([a["Gh"] for a in maps]), "hh": np.concatenate([a["hh"] for a in maps])}


def step_responses(
    systems: Sequence[TrackingSystem],
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Stage-2 cost and grid peaks of one (K, L) at every system at once, from the closed loops themselves.

    The responses of :func:`step_basis` with L fixed (``b_j = B1 e_j + B2 L e_j`` drives the loop), for all
    systems and channels in one batch: exact ZOH of ``[x_a; r_j; 1]`` on the stage-2 grid.  Continuous
    systems and ``L r`` (``lags == (0,)``) only: the robust design's.

    Returns
    -------
    cost : ndarray, shape (S,)
        ``int_0^T ||R^1/2 E(t; L) R^-1/2||_F^2 dt`` on the grid (the stage-2 cost at that L), s.
    peak : ndarray, shape (S, m)
        ``max_k ||h_i(t_k; L) R^-1/2||`` (:func:`grid_peak` at that L).
    """
    A_a = np.array([s.A_a for s in systems])
    B2 = np.array([s.B2 for s in systems])
    S, N, _ = B2.shape
    p = omega.size
    A_r, B_r, C_r = state_space(omega)
    Cx = np.hstack([systems[0].C_t, np.zeros((p, p))])
    steps = round(cfg.horizon / cfg.dt)
    # one loop per system, every channel's step at once: state [x_a; r; c], the targets c held (c' = 0)
    M = N + 3 * p
    big = np.zeros((S, M, M))
    big[:, :N, :N] = A_a + B2 @ K
    big[:, :N, N : N + 2 * p] = (systems[0].B1 + B2 @ L) @ C_r  # b_j = B1 e_j + B2 L e_j drives on r_j
    big[:, N : N + 2 * p, N : N + 2 * p] = A_r
    big[:, N : N + 2 * p, N + 2 * p :] = B_r
    Phi = expm(big * cfg.dt)
    # z_k = Phi^k z_0 (z_0 = [0; 0; e_j] per channel j), k = 1 .. steps, as columns k p + j, by doubling: the n
    # steps known times Phi^n give the next n (log2(steps) products)
    traj = np.empty((S, M, steps * p))
    traj[:, :, :p] = Phi[:, :, N + 2 * p :]
    done, power = 1, Phi
    while done < steps:
        n = min(done, steps - done)
        traj[:, :, done * p : (done + n) * p] = power @ traj[:, :, : n * p]
        done += n
        if done < steps:  # n was done / 2: Phi^done = (Phi^n)^2
            power = power @ power
    traj = traj.reshape(S, M, steps, p)
    x = traj[:, :N].transpose(2, 0, 3, 1)  # (T, S, p, N): x_a of a unit step on channel j
    g = traj[:, N : N + 2 * p : 2][:, np.arange(p), :, np.arange(p)].transpose(2, 1, 0)  # (T, S, p): r_j of step j
    Rh = cholesky(R, lower=False)
    Rm12 = inverse_sqrt(R)
    E = g[..., None, :] * np.eye(p) - np.swapaxes(x @ Cx.T, -1, -2)  # E(t)[k, j] = delta_kj g_j - (C_x x_j)_k
    H = np.swapaxes(x @ K.T, -1, -2) + g[..., None, :] * L  # H(t)[i, j] = (K x_j)_i + g_j L[i, j]
    cost = cfg.dt * np.sum((Rh @ E @ Rm12) ** 2, axis=(0, 2, 3))
    peak = np.linalg.norm(H @ Rm12, axis=3).max(axis=0)
    return cost, peak


def vec(L: np.ndarray) -> np.ndarray:
    """Column-major ``vec(L)``, shape (m p,)."""
    return L.reshape(-1, order="F")


def unvec(l: np.ndarray, m: int) -> np.ndarray:
    """Invert :func:`vec`: shape (m, p), C-contiguous.

    A Fortran-ordered L changes the BLAS summation order of ``L @ r``, so a replay from the recorded
    gains would differ in the last bits.
    """
    return np.ascontiguousarray(l.reshape(m, -1, order="F"))


def least_squares_L(maps: dict[str, np.ndarray], m: int) -> np.ndarray:
    """Return the L minimising the stage-2 cost without the authority constraint, shape (m, p)."""
    G = maps["Ge"]
    return unvec(np.linalg.solve(G.T @ G, -G.T @ maps["he"]), m)  # normal equations: m p unknowns only


def grid_peak(maps: dict[str, np.ndarray], L: np.ndarray, m: int) -> np.ndarray:
    """``max_k ||h_i(t_k) R^-1/2||`` per input on the grid, shape (m,)."""
    v = (maps["Gh"] @ vec(L) + maps["hh"]).reshape(-1, m, maps["p"])
    return np.linalg.norm(v, axis=2).max(axis=0)


def feedforward(
    maps: dict[str, np.ndarray], m: int, u_max: float, solver: str = "CLARABEL"
) -> tuple[np.ndarray | None, float, str]:
    """Stage 2: min ``||Ge l + he||^2`` s.t. ``||h_i(t_k) R^-1/2|| <= u_max``; returns (L, cost, solver status).

    The cost enters through the Cholesky factor of ``Ge^T Ge`` (m p columns instead of T p p rows).  The cone
    constraints are generated as needed: rows whose least-squares value exceeds half of u_max
    first, then every row the last solution violates, until none is (at most 10 rounds).
    """
    import cvxpy as cp

    mp = maps["Ge"].shape[1]
    p = maps["p"]
    Ge, he = maps["Ge"], maps["he"]
    Rf = cholesky(Ge.T @ Ge, lower=False)  # ||Ge l + he||^2 = ||Rf l + b||^2 + const
    b = np.linalg.solve(Rf.T, Ge.T @ he)
    const = float(he @ he - b @ b)
    Gh, hh = maps["Gh"].reshape(-1, p, mp), maps["hh"].reshape(-1, p)

    def row_norms(l: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.einsum("rkl,l->rk", Gh, l) + hh, axis=1)

    l_ls = np.linalg.solve(Rf, -b)
    active = np.nonzero(row_norms(l_ls) > 0.5 * u_max)[0]
    lv = cp.Variable(mp)
    status = "optimal"
    for _ in range(10):
        rows = cp.reshape(Gh[active].reshape(-1, mp) @ lv + hh[active].reshape(-1), (active.size, p), order="C")
        cons = [cp.norm(rows, 2, axis=1) <= u_max] if active.size else []
        prob = cp.Problem(cp.Minimize(cp.sum_squares(Rf @ lv + b)), cons)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=solver)
            except cp.error.SolverError as exc:
                return None, math.inf, f"solver_error: {str(exc).splitlines()[0]}"
        status = str(prob.status)
        if lv.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return None, math.inf, status
        l = np.asarray(lv.value)
        violated = np.setdiff1d(np.nonzero(row_norms(l) > u_max * (1.0 + 1e-7))[0], active)
        if violated.size == 0:
            return unvec(l, m), float(prob.value) + const, status
        active = np.union1d(active, violated)
    return None, math.inf, f"{status} but the grid constraint is still violated after 10 rounds"


#: Fraction of the authority kept back on the grid for the inter-sample difference to the rigorous bound.
GRID_MARGIN = 0.02


def synthesize_tracking(
    sys: TrackingSystem,
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
    vertices: Sequence[TrackingSystem] = (),
    step_bound: Callable[[TrackingSystem, np.ndarray, np.ndarray], float] | None = None,
    stage1: Callable[[Any], tuple[float, np.ndarray, Any, str, int] | None] | None = None,
) -> SynthesisResult:
    """Run the three stages (module docstring); with ``vertices``, robustly over their polytope.

    Parameters
    ----------
    sys : TrackingSystem
        Augmented plant (eq. 2-3).
    R : ndarray, shape (p, p)
        Step set ``c^T R c <= 1`` (eq. 7).
    omega : ndarray, shape (p,)
        Reference-model bandwidths, rad/s.
    cfg : TrackingConfig
    vertices : sequence of TrackingSystem
        Vertex systems of an uncertainty polytope (:func:`certify.vertices.vertex_system`).  Stage 1
        then uses one X, W for all of them; stage 2 keeps the cost of ``sys`` (nominal tracking) and
        imposes the authority cones of ``sys`` and of every vertex; the search and the rigorous bound
        take the worst of them.  Empty: the nominal design.
    step_bound : callable, optional
        ``(system, K, L) -> float``: the rigorous worst ``|u_i|`` (or servo output) over the step set that
        stage 3 holds to ``authority_margin``; default :func:`certify.vertices.step_sets_at` on the systems' own
        continuous loops.  A sampled design passes its flying loop's (:func:`heli_lmi_ros.certify.sampled.step_set`).
    stage1 : callable, optional
        ``(stage-1 solver) -> (q, K, X, status, solves)`` or None: chooses the integral weight instead of
        the authority-driven search of stage 3 (a sampled design chooses it by its margins); None from it
        fails the design with ``stage1_failed``.

    Returns
    -------
    SynthesisResult
        ``mode`` "certified", ``design`` "tracking" ("robust" with vertices); ``gamma`` is
        the computed ``||T_rz||_inf`` of the final gains on ``sys`` (no SDP gamma), ``X`` None.
    """
    name = "robust" if vertices else "tracking"
    # the nominal system first (its cost), then every vertex that differs from it
    systems = [sys] + [v for v in vertices if not (np.array_equal(v.A_a, sys.A_a) and np.array_equal(v.B2, sys.B2))]

    def worst_bound(K: np.ndarray, L: np.ndarray) -> float:
        """Return the rigorous step-set bound of stage 3 over every system (the default: all their loops at once)."""
        if step_bound is None:
            return max(float(wc.bound.max()) for wc in step_sets_at(systems, K, L, R, omega))
        return max(step_bound(s, K, L) for s in systems)

    bad = unstabilisable_modes(sys)
    if bad:
        modes = ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in bad)
        return SynthesisResult(
            status=Status.INFEASIBLE,
            mode="certified",
            solver="PBH test",
            reason=f"(A_a, B2) is not stabilisable: no input moves the eigenvalue(s) {modes}; "
            "check the model's control derivatives and the tracked states",
            design=name,
        )
    t0 = time.perf_counter()
    if sys.Ts > 0.0 and vertices:
        return _failed(name, f"{name} design: a model set is not supported on a sampled design model yet")
    lmi = SampledStateFeedback(sys, R, cfg) if sys.Ts > 0.0 else StateFeedbackLMI(sys, R, cfg, vertices)
    target = cfg.authority_margin * (1.0 - GRID_MARGIN)
    tried: dict[float, tuple[Any, ...]] = {}
    predictor: dict[str, Any] = {}
    if stage1 is not None:
        chosen = stage1(lmi)
        if chosen is None:
            reason = f"{name} design: no integral weight in {cfg.integral_range} meets the stage-1 goals"
            return replace(_failed(name, reason), stage1_failed=True)
        q, K, X, status, solves = chosen
    else:
        found = _authority_weight(lmi, systems, R, omega, cfg, target, name, predictor)
        if isinstance(found, SynthesisResult):
            return found
        q, K, X, status, solves, tried = found
    q_text = ", ".join(f"{v:.4g}" for v in np.atleast_1d(q))
    cones = ConeSet(systems, K, R, omega, cfg)
    u_max = target
    programs = 0
    for _ in range(4):
        L, cost, fstatus, n = cones.feedforward(u_max)
        programs += n
        if L is None:
            return _failed(name, f"{name} design: the feedforward program failed at q=({q_text}) ({fstatus})")
        bound = worst_bound(K, L)
        if bound <= cfg.authority_margin:
            break
        u_max *= cfg.authority_margin / bound * (1.0 - 1e-3)
    else:
        return _failed(
            name, f"{name} design: rigorous step-set bound {bound:.4g} > authority_margin after 4 tightenings"
        )
    # a sampled design's norm (FIR taps: a larger state) is computed once, by its certificates
    hinf = hinf_norm(closed_loop(sys, K, L))[0] if sys.Ts == 0.0 else None
    return SynthesisResult(
        status=Status.OPTIMAL,
        reason="",
        mode="certified",
        K=K,
        L=L,
        gamma=hinf,
        solver=cfg.solver,
        solver_status=f"stage 1: {status}; stage 2: {fstatus}",
        solve_time_s=time.perf_counter() - t0,
        solves=solves + sum(bool(r["added"]) for r in getattr(lmi, "rounds", ())),  # the stage-1 SDPs, cuts too
        design=name,
        decay_rate=cfg.decay_rate,
        authority_margin=cfg.authority_margin,
        report={
            "gamma_source": "computed ||T_rz||_inf of the final gains (no SDP gamma in this design)",
            "integral_weight_q": q if isinstance(q, float) else [float(v) for v in q],
            "weight_search": cfg.weight_search,
            "q_search": sorted((math.exp(x), v[3]) for x, v in tried.items()),
            "q_predictor": predictor or None,
            "tracking_cost": cost,
            "grid_u_max": u_max,
            "feedforward_programs": programs,
            "authority_systems": len(systems),
            "cutting_plane": cutting_plane_report(lmi, cones, systems, vertices),
            "step_set_bound": bound,
            "stage1_X": X,  # the LMI's X = P^-1 (K = W X^-1): re-checkable decay-rate certificate, no E(P) claim
        },
    )


class ConeSet:
    """Stage 2 over several systems for one K, with the cones of the systems that bind (a cutting plane).

    The program of :func:`feedforward` carries the nominal model's cones and those of the *active*
    systems; after each solve every system's grid peak at that L is computed at once
    (:func:`step_responses`), and the CUTS_PER_ROUND systems most above ``u_max`` join the active set,
    until none is.  The active set's program is a relaxation of the all-system one, so its optimum,
    feasible for every system, is the all-system optimum.  Without ``cfg.stage2_cuts`` (or with fewer than
    three systems) every system is active from the start.  The active set persists across calls (the tightenings).
    """

    def __init__(
        self, systems: Sequence[TrackingSystem], K: np.ndarray, R: np.ndarray, omega: np.ndarray, cfg: TrackingConfig
    ) -> None:
        self.systems, self.K, self.R, self.omega, self.cfg = systems, K, R, omega, cfg
        self.active = [0] if cfg.stage2_cuts and len(systems) > 2 else list(range(len(systems)))
        self.maps: dict[int, dict[str, np.ndarray]] = {}
        self.rounds: list[dict[str, Any]] = []

    def feedforward(self, u_max: float) -> tuple[np.ndarray | None, float, str, int]:
        """:func:`feedforward` at ``u_max`` until every system's grid peak is within it; (L, cost, status, programs)."""
        programs = 0
        while True:
            for i in self.active:
                if i not in self.maps:
                    self.maps[i] = stacked_maps([self.systems[i]], self.K, self.R, self.omega, self.cfg)
            programs += 1
            L, cost, status = feedforward(
                merge_maps([self.maps[i] for i in self.active]), self.systems[0].m, u_max, self.cfg.solver
            )
            if L is None or len(self.active) == len(self.systems):
                return L, cost, status, programs
            peak = step_responses(self.systems, self.K, L, self.R, self.omega, self.cfg)[1].max(axis=1)
            added = most_violated(peak - u_max * (1.0 + 1e-7), self.active)
            self.rounds.append(
                {"u_max": u_max, "active": len(self.active), "worst_grid_peak": float(peak.max()), "added": added}
            )
            if not added:
                return L, cost, status, programs
            self.active += added


def cutting_plane_report(
    lmi: Any, cones: ConeSet, systems: Sequence[TrackingSystem], vertices: Sequence[TrackingSystem]
) -> dict[str, Any] | None:
    """Return the rounds and active vertices of the robust design's cutting planes (indices into ``vertices``).

    None for the nominal design.
    """
    if not vertices:
        return None
    # stage 2's systems are the nominal model and the vertices that differ from it
    index = {id(v): k for k, v in enumerate(vertices)}
    stage2 = [index[id(systems[i])] for i in cones.active if i > 0]
    return {
        "vertices": len(vertices),
        "stage1_rounds": len(lmi.rounds),
        "stage1_vertices": sorted(lmi.active),
        "stage1_trace": lmi.rounds,
        "stage2_rounds": len(cones.rounds),
        "stage2_vertices": sorted(stage2),
        "stage2_trace": [{**r, "added": [index[id(systems[i])] for i in r["added"]]} for r in cones.rounds],
    }


def _authority_weight(
    lmi: StateFeedbackLMI,
    systems: Sequence[TrackingSystem],
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
    target: float,
    name: str,
    predictor: dict[str, Any] | None = None,
) -> tuple[Any, ...] | SynthesisResult:
    """Stage 3's search: the q whose least-squares L just reaches ``target`` (module docstring).

    Returns ``(q, K, X, status, solves, tried)`` or the failed :class:`SynthesisResult`; ``predictor`` receives
    the first step's prediction (:func:`_predicted_step`: its vertices, q, peak, slope and predicted q), if any
    (None: not kept).
    """
    sys = systems[0]
    tried: dict[float, tuple[Any, ...]] = {}
    predictor = {} if predictor is None else predictor

    def peak_at(K: np.ndarray) -> float:
        """Return the least-squares L's grid peak over every system (the cost is the nominal model's)."""
        maps = stacked_maps(systems[:1], K, R, omega, cfg)
        L = least_squares_L(maps, sys.m)
        return float(
            (step_responses(systems, K, L, R, omega, cfg)[1] if len(systems) > 1 else grid_peak(maps, L, sys.m)).max()
        )

    def excess(log_q: float) -> float:
        if log_q in tried:  # brentq re-evaluates the bracket's ends
            return tried[log_q][3] - target
        K, X, status = lmi.solve(math.exp(log_q))
        if K is None:
            tried[log_q] = (None, None, status, math.inf)
            return math.inf
        peak = peak_at(K)
        tried[log_q] = (K, X, status, peak)
        if abs(peak - target) <= cfg.search_ftol * target:
            raise _TargetReachedError
        return peak - target

    lo, hi = (math.log(v) for v in cfg.integral_range)
    # Bracket the root from the initial weight outwards in steps of log 3, then Brent's method; stop as
    # soon as the least-squares peak is within search_ftol of the target (stage 2 enforces it exactly).
    # Over many vertices the first step is predicted instead (:func:`_predicted_step`).
    a = b = math.log(cfg.initial_weight)
    try:
        fa = fb = excess(a)
        step = math.log(3.0) if fa < 0.0 else -math.log(3.0)
        jump = _predicted_step(lmi, peak_at, a, fa + target, target, step, predictor) if math.isfinite(fa) else None
        while math.isfinite(fa):
            b = min(max(a + (step if jump is None else jump), lo), hi)
            jump = None
            fb = excess(b)
            if b == a or not math.isfinite(fb) or (fa < 0.0) != (fb < 0.0):
                break
            a, fa = b, fb
        if math.isfinite(fa) and math.isfinite(fb) and (fa < 0.0) != (fb < 0.0):
            brentq(excess, min(a, b), max(a, b), xtol=cfg.search_xtol)
    except _TargetReachedError:
        pass
    if not any(v[0] is not None for v in tried.values()):
        first = next(iter(tried.values()))
        return _failed(name, f"{name} design: the state-feedback LMI failed at q={cfg.initial_weight:g} ({first[2]})")
    # Every evaluated K is usable: take the one whose least-squares L comes nearest to the target
    # (stage 2 then enforces u_max whichever side it is on).
    log_q = min((x for x, v in tried.items() if v[0] is not None), key=lambda x: abs(tried[x][3] - target))
    K, X, status, _ = tried[log_q]
    q: float | np.ndarray = math.exp(log_q)
    solves = len(tried) + bool(predictor)  # the predictor's SDP too
    if cfg.weight_search == "per_channel":
        found = per_channel_weights(lmi, systems, R, omega, cfg, q, target)
        if found is None:
            return _failed(name, f"{name} design: stage 2 failed at every integral weight of the per-channel search")
        q, K, X, status, n = found
        solves += n
    return q, K, X, status, solves, tried


def _predicted_step(
    lmi: Any,
    peak_at: Callable[[np.ndarray], float],
    x0: float,
    peak0: float,
    target: float,
    step: float,
    report: dict[str, Any],
) -> float | None:
    """First step of the weight search on log q, from a stage-1 SDP over the vertices the first solve leans on.

    The vertices carrying PREDICTOR_DUAL_SHARE of the first solve's dual mass
    (:meth:`StateFeedbackLMI.binding_vertices`) make a smaller SDP whose peak moves with q as the full one's.  It is
    solved at ``x0 + step`` (the step the search would take), and the log-log secant through ``(x0, peak0)`` and that
    point predicts the root.  The predictor only places the next full solve: the search's stopping rule and
    bracketing are unchanged, and a full solve at the predicted q that misses the tolerance continues the search from
    there.  None (the plain step) without vertices, when the binding set is not smaller than half of them, or when
    the smaller SDP's peak does not rise with q.
    """
    vertices = lmi.binding_vertices() if isinstance(lmi, StateFeedbackLMI) and lmi.vertices else []
    if not vertices or 2 * len(vertices) > len(lmi.vertices):
        return None
    small = StateFeedbackLMI(lmi.sys, lmi.R, lmi.cfg, [lmi.vertices[i] for i in vertices])
    report.update(vertices=len(vertices), q=math.exp(x0 + step))
    K, _, _ = small.solve(report["q"])
    if K is None:
        return None
    report["peak"] = peak = peak_at(K)
    report["slope"] = slope = (math.log(peak) - math.log(peak0)) / step  # d log(peak) / d log(q), smaller SDP
    if not slope > 0.0:
        return None
    predicted = (math.log(target) - math.log(peak0)) / slope
    report["predicted_q"] = math.exp(x0 + predicted)
    return predicted


def cone_limited_gains(
    lmi: StateFeedbackLMI,
    q: float | np.ndarray,
    systems: Sequence[TrackingSystem],
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
    u_max: float,
) -> tuple[float, np.ndarray | None, np.ndarray | None, str, np.ndarray | None]:
    """Stage 1 at integral weight(s) q, then stage 2 for that K under every system's cones at ``u_max``.

    Returns
    -------
    (stage-2 cost, K, X, stage-1 status, L); the cost is inf and K, X, L are None when either stage
    gave no point.
    """
    K, X, status = lmi.solve(q)
    if K is None:
        return math.inf, None, None, status, None
    L, cost, _ = feedforward(stacked_maps(systems, K, R, omega, cfg), systems[0].m, u_max, cfg.solver)
    return (cost, K, X, status, L) if L is not None else (math.inf, None, None, status, None)


def per_channel_weights(
    lmi: StateFeedbackLMI,
    systems: Sequence[TrackingSystem],
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
    q0: float,
    u_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, int] | None:
    """Coordinate search of ``weight_search: per_channel``: each log q_j in turn minimises the stage-2 cost.

    From q_j = q0 for all j.  The cost of a trial q is that of :func:`cone_limited_gains`: the least
    nominal tracking cost under every system's cones at ``u_max``; a channel keeps its old q unless the
    bounded 1-D search found a lower one.

    Returns
    -------
    (q, K, X, stage-1 status, stage-1 solves), q of shape (p,); None if stage 2 failed at every trial.
    """

    def stage2_cost(q: np.ndarray) -> tuple[float, tuple[Any, ...] | None]:
        cost, K, X, status, _ = cone_limited_gains(lmi, q, systems, R, omega, cfg, u_max)
        return cost, None if K is None else (K, X, status)

    q = np.full(systems[0].p, q0)
    best, point = stage2_cost(q)
    solves = 1
    bounds = tuple(math.log(v) for v in cfg.integral_range)
    for j in range(q.size):
        seen: dict[float, tuple[float, tuple[Any, ...] | None]] = {}

        def trial(log_qj: float, j: int = j, seen: dict = seen) -> float:
            q_trial = q.copy()
            q_trial[j] = math.exp(log_qj)
            seen[log_qj] = stage2_cost(q_trial)
            return seen[log_qj][0]

        minimize_scalar(trial, bounds=bounds, method="bounded", options={"xatol": cfg.search_xtol})
        solves += len(seen)
        x = min(seen, key=lambda v: seen[v][0])
        if seen[x][0] < best:
            q[j] = math.exp(x)
            best, point = seen[x]
    return None if point is None else (q, *point, solves)


class _TargetReachedError(Exception):
    """Ends the stage-3 root search early."""


def _failed(name: str, reason: str) -> SynthesisResult:
    return SynthesisResult(status=Status.NUMERICAL_FAILURE, reason=reason, mode="certified", design=name)
