"""LMI synthesis of ``u = K x_a + L r`` (paper eq. 4): the ``paper`` and ``certified`` SDPs.

Both modes use the congruence variables of eq. 20-22: ``X = P^-1``, ``W = K X``, and return
``K = W X^-1``.

``paper``
    Eq. 23-24 as printed, for a fixed ``tau1``: minimise ``gamma^2`` over ``X, W, L, tau2``
    with ``0 <= tau2 < tau1``.  The (1,1) block of eq. 23 is read as
    ``He(A_a X + B2 W) + tau1 X``.
``certified``
    Three separately stated conditions on one common ``X`` (DESIGN.md fixes (a)-(d)):

    * bounded-real lemma, no S-procedure terms mixed in, so ``gamma`` bounds the L2 gain
      ``r -> z`` of the closed loop (eq. 5);
    * invariance of ``E(X^-1)`` for every ``r(t)`` in the scaled set ``r^T R r <= rho^2``
      (S-procedure with ``tau2 = tau1``, the only value that makes it sound);
    * per-channel ``|u_i| <= 1`` on ``lambda x^T P x + (1 - lambda) r^T R r / rho^2 <= 1``,
      which contains the product of both ellipsoids (fix of the ``sqrt(2)`` of eq. 18).

    ``tau1`` enters bilinearly; it is searched on ``log(tau1)`` (scan + scipy bounded Brent).  The
    saturation claim for the paper's reference set itself (steps with ``c^T R c <= 1``
    through the reference models) is then certified exactly by :mod:`heli_lmi_ros.certify.continuous`.

Certified mode solves for the performance output ``z / s`` (:func:`output_scale`, s = 1 at unit
weights) and reports ``gamma = s gamma~``, so weights up to 100 keep the bounded-real block near unit size.

Every point a solver returns is re-evaluated (:func:`verify_point`) before it counts, and a
failed solve is told infeasible or numerical by a phase-1 problem (largest common strictness
margin of the LMIs).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.linalg import spd_inverse, sym
from heli_lmi_ros.design.result import MODES, Status, SynthesisResult
from heli_lmi_ros.errors import ConfigError

#: Strictness margin of every "< 0" / "> 0" (``M <= -LMI_MARGIN I``): well above Clarabel's default
#: 1e-8 feasibility tolerance, so a returned point satisfies the strict inequality, not only its closure.
LMI_MARGIN = 1e-6
#: A returned point is accepted when each LMI holds with ACCEPT_FRACTION * LMI_MARGIN (see verify_point).
ACCEPT_FRACTION = 0.5
#: Bound on gamma^2 in the phase-1 problem (keeps it bounded; far above any useful gamma).
G2_MAX = 1e8
#: Per-solver options: SCS is only the fallback, so its iteration budget is bounded (about 10 s here).
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"SCS": {"max_iters": 20000}}
#: Each solver's own wall-time limit option, set to what is left of the synthesis budget.
TIME_LIMIT_OPTION = {"CLARABEL": "time_limit", "SCS": "time_limit_secs"}
#: A returned X with a larger condition number is treated as a numerical failure.
MAX_COND_X = 1e12


@dataclass(frozen=True)
class SynthesisConfig:
    """Synthesis settings (every field is validated by :meth:`validated`).

    Attributes
    ----------
    mode : {"paper", "certified"}
    R : ndarray, shape (p, p)
        Reference ellipsoid ``r^T R r <= 1`` (eq. 7), symmetric positive definite.
    tau1 : float or None
        S-procedure multiplier / decay parameter, 1/s; None in certified mode searches it.
    tau1_range : (float, float)
        Search interval for ``tau1`` in certified mode, 1/s.
    invariant_scale : float
        rho in (0, 1]: certified mode proves the arbitrary-reference guarantee for
        ``r^T R r <= rho^2``.
    lambda_split : float
        lambda in (0, 1), weight of the state ellipsoid in the saturation LMI (certified).
    solver : str
        cvxpy solver name; ``fallback_solvers`` are tried if it fails numerically.
    """

    mode: str = "certified"
    R: np.ndarray = field(default_factory=lambda: paper_R())
    tau1: float | None = None
    tau1_range: tuple[float, float] = (0.05, 10.0)
    invariant_scale: float = 0.05
    lambda_split: float = 0.5
    solver: str = "CLARABEL"
    fallback_solvers: tuple[str, ...] = ("SCS",)
    tau1_scan_points: int = 5
    search_iterations: int = 6
    time_budget_s: float = 15.0

    def validated(self, p: int) -> SynthesisConfig:
        """Return a copy with ``R`` as a float array, raising ConfigError on any bad field."""
        if self.mode not in MODES:
            raise ConfigError(f"'mode' must be one of {list(MODES)}, got {self.mode!r}")
        R = np.asarray(self.R, dtype=float)
        if R.shape != (p, p):
            raise ConfigError(f"'R' must be a {p}x{p} matrix (one row per reference), got shape {R.shape}")
        if not np.all(np.isfinite(R)) or not np.allclose(R, R.T, rtol=0.0, atol=1e-12 * np.abs(R).max()):
            raise ConfigError("'R' must be finite and symmetric")
        if np.linalg.eigvalsh(R).min() <= 0.0:
            raise ConfigError(f"'R' must be positive definite, eigenvalues {np.linalg.eigvalsh(R).tolist()}")
        if self.tau1 is None:
            if self.mode == "paper":
                raise ConfigError("'tau1' is required in paper mode (the paper uses 14)")
        elif not (math.isfinite(self.tau1) and self.tau1 > 0.0):
            raise ConfigError(f"'tau1' must be a finite number > 0 (1/s), got {self.tau1!r}")
        lo, hi = self.tau1_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ConfigError(f"'tau1_range' must satisfy 0 < low < high, got {self.tau1_range!r}")
        if not (0.0 < self.invariant_scale <= 1.0):
            raise ConfigError(f"'invariant_scale' must be in (0, 1], got {self.invariant_scale!r}")
        if not (0.0 < self.lambda_split < 1.0):
            raise ConfigError(f"'lambda_split' must be in (0, 1), got {self.lambda_split!r}")
        if not 2 <= self.tau1_scan_points <= 50:
            raise ConfigError(f"'tau1_scan_points' must be in [2, 50], got {self.tau1_scan_points!r}")
        if not 1 <= self.search_iterations <= 50:
            raise ConfigError(f"'search_iterations' must be in [1, 50], got {self.search_iterations!r}")
        if not (math.isfinite(self.time_budget_s) and self.time_budget_s > 0.0):
            raise ConfigError(f"'time_budget_s' must be a number > 0 (s), got {self.time_budget_s!r}")
        installed = _installed_solvers()
        for name in (self.solver, *self.fallback_solvers):
            if name.upper() not in installed:
                raise ConfigError(f"'solver' {name!r} is not installed; installed SDP solvers: {sorted(installed)}")
        return replace(
            self, R=R, solver=self.solver.upper(), fallback_solvers=tuple(s.upper() for s in self.fallback_solvers)
        )


def paper_R() -> np.ndarray:
    """R of eq. 25: ``|u| <= 10 m/s, |v| <= 4 m/s, |w| <= 4 m/s, |psi| <= pi/4 rad``."""
    return np.diag([1 / 10**2, 1 / 4**2, 1 / 4**2, 1 / (math.pi / 4) ** 2])


def _installed_solvers() -> set[str]:
    import cvxpy as cp

    return {s.upper() for s in cp.installed_solvers()}


def lmi_terms(
    sys: TrackingSystem, cfg: SynthesisConfig, X: Any, W: Any, L: Any, g2: Any, tau1: Any, tau2: Any, bmat: Callable
) -> list[tuple[str, int, Any]]:
    """List the LMIs of ``cfg.mode`` as ``(name, sign, M)``: sign -1 states ``M < 0``, +1 states ``M > 0``.

    Written once for cvxpy expressions (``bmat=cp.bmat``) and for numbers (``bmat=np.block``), so
    the verification of a returned point evaluates exactly the matrices the SDP constrains.
    Shapes: X (N, N), W (m, N), L (m, p), g2 = gamma^2, tau1, tau2 scalars (1/s).
    """
    N, p, m, nz = sys.A_a.shape[0], sys.p, sys.m, sys.C.shape[0]
    AX = sys.A_a @ X + sys.B2 @ W
    Bc = sys.B1 + sys.B2 @ L  # eq. 5
    Cz = sys.C @ X + sys.D2 @ W
    Dz = sys.D1 + sys.D2 @ L
    R = cfg.R
    terms: list[tuple[str, int, Any]] = [("X > 0", 1, X)]
    if cfg.mode == "paper":
        M23 = bmat(
            [
                [AX + AX.T + tau1 * X, Bc, Cz.T],
                [Bc.T, -g2 * np.eye(p) - tau2 * R, Dz.T],
                [Cz, Dz, -np.eye(nz)],
            ]
        )  # eq. 23
        M24 = bmat([[X, np.zeros((N, p)), W.T], [np.zeros((p, N)), R, L.T], [W, L, np.eye(m)]])  # eq. 24
        terms += [("eq. 23", -1, M23), ("eq. 24", 1, M24), ("tau2 < tau1 (eq. 11)", 1, (tau1 - tau2) * np.ones((1, 1)))]
        return terms
    brl = bmat([[AX + AX.T, Bc, Cz.T], [Bc.T, -g2 * np.eye(p), Dz.T], [Cz, Dz, -np.eye(nz)]])
    R_inv = R / cfg.invariant_scale**2
    inv = bmat([[AX + AX.T + tau1 * X, Bc], [Bc.T, -tau1 * R_inv]])
    terms += [("bounded-real lemma", -1, brl), ("invariance of E(P)", -1, inv)]
    lam = cfg.lambda_split
    for i in range(m):
        w_i, l_i = W[i : i + 1, :], L[i : i + 1, :]
        sat = bmat(
            [
                [lam * X, np.zeros((N, p)), w_i.T],
                [np.zeros((p, N)), (1 - lam) * R_inv, l_i.T],
                [w_i, l_i, np.ones((1, 1))],
            ]
        )
        terms.append((f"saturation |u_{i}| <= 1", 1, sat))
    return terms


def verify_point(sys: TrackingSystem, cfg: SynthesisConfig, point: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Evaluate every LMI of the mode at a returned point, independently of the solver's status.

    ``M < 0`` is accepted when ``lambda_max(M) + e <= -LMI_MARGIN / 2`` and ``M > 0`` when
    ``lambda_min(M) - e >= LMI_MARGIN / 2``, with ``e = k eps ||M||_F`` (k the size of M) bounding
    the error of ``eigvalsh``.  The SDP imposes the margin LMI_MARGIN; a solver meets it up to its
    feasibility tolerance (1e-8), so half the margin is a strict inequality with room to spare.

    Returns
    -------
    dict
        ``{name: {"passed": bool, "value": worst eigenvalue (widened by e), "limit": float}}``.
    """
    terms = lmi_terms(sys, cfg, point["X"], point["W"], point["L"], point["g2"], point["tau1"], point["tau2"], np.block)
    checks: dict[str, dict[str, Any]] = {}
    for name, sign, M in terms:
        M = sym(np.atleast_2d(np.asarray(M, dtype=float)))
        ev = np.linalg.eigvalsh(M)
        err = M.shape[0] * np.finfo(float).eps * float(np.linalg.norm(M))
        if sign < 0:
            value, limit = float(ev.max()) + err, -ACCEPT_FRACTION * LMI_MARGIN
            passed = value <= limit
        else:
            value, limit = float(ev.min()) - err, ACCEPT_FRACTION * LMI_MARGIN
            passed = value >= limit
        checks[name] = {"passed": bool(passed and np.isfinite(value)), "value": value, "limit": limit}
    return checks


class _Problem:
    """The SDP (minimise gamma^2) and its phase-1 twin (maximise the common strictness margin t).

    Both are built once with a cvxpy Parameter for tau1, so the tau1 search only re-solves.  The
    phase-1 problem is always feasible and bounded (the constant blocks cap t), so an interior-point
    solver answers it reliably: ``t* < LMI_MARGIN`` means the SDP at this tau1 has no point with
    the required margin, which tells infeasibility from a numerical failure of the SDP.
    """

    def __init__(self, sys: TrackingSystem, cfg: SynthesisConfig) -> None:
        import cvxpy as cp

        N, p, m = sys.A_a.shape[0], sys.p, sys.m
        self.X = cp.Variable((N, N), symmetric=True)
        self.W = cp.Variable((m, N))
        self.L = cp.Variable((m, p))
        self.g2 = cp.Variable(nonneg=True)
        self.tau1 = cp.Parameter(nonneg=True)
        self.tau2 = cp.Variable(nonneg=True) if cfg.mode == "paper" else None
        self.t = cp.Variable()
        tau2 = self.tau1 if self.tau2 is None else self.tau2
        terms = lmi_terms(sys, cfg, self.X, self.W, self.L, self.g2, self.tau1, tau2, cp.bmat)

        def constraints(margin: Any) -> list[Any]:
            out = []
            for _, sign, M in terms:
                eye = np.eye(M.shape[0])
                out.append(sym(M) << -margin * eye if sign < 0 else sym(M) >> margin * eye)
            return out

        self.problem = cp.Problem(cp.Minimize(self.g2), constraints(LMI_MARGIN))
        self.phase1 = cp.Problem(cp.Maximize(self.t), [*constraints(self.t), self.g2 <= G2_MAX])

    def _run(self, problem: Any, tau1: float, solver: str, time_limit: float | None) -> str:
        import cvxpy as cp

        self.tau1.value = tau1
        options = dict(SOLVER_OPTIONS.get(solver, {}))
        if time_limit is not None and solver in TIME_LIMIT_OPTION:
            options[TIME_LIMIT_OPTION[solver]] = max(time_limit, 0.1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                problem.solve(solver=solver, **options)
            except cp.error.SolverError as exc:
                return f"solver_error: {str(exc).splitlines()[0]}"
        return str(problem.status)

    def _point(self, tau1: float) -> dict[str, Any]:
        return {
            "X": self.X.value.copy(),
            "W": self.W.value.copy(),
            "L": self.L.value.copy(),
            "g2": float(self.g2.value),
            "tau1": tau1,
            "tau2": float(self.tau2.value) if self.tau2 is not None else tau1,
        }

    def solve(self, tau1: float, solver: str, time_limit: float | None = None) -> tuple[str, dict[str, Any] | None]:
        """Solve the SDP at ``tau1`` (within ``time_limit`` s); returns (solver status, unverified point or None)."""
        import cvxpy as cp

        status = self._run(self.problem, tau1, solver, time_limit)
        if self.X.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return status, None
        return status, self._point(tau1)

    def margin(self, tau1: float, solver: str, time_limit: float | None = None) -> tuple[str, float | None]:
        """Phase 1 at ``tau1``: (solver status, the largest common strictness margin t*, or None)."""
        import cvxpy as cp

        status = self._run(self.phase1, tau1, solver, time_limit)
        if self.t.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return status, None
        return status, float(self.t.value)


def unstabilisable_modes(sys: TrackingSystem, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A_a with Re >= 0 (``|z| >= 1`` for a sampled model) that B2 cannot move (PBH test).

    Empty if (A_a, B2) is stabilisable.
    """
    N = sys.A_a.shape[0]
    scale = max(1.0, np.linalg.norm(np.hstack([sys.A_a, sys.B2]), 2))
    bad = []
    for lam in np.linalg.eigvals(sys.A_a):
        if (abs(lam) >= 1.0 - tol * scale) if sys.Ts > 0.0 else (lam.real >= -tol * scale):
            smin = np.linalg.svd(np.hstack([sys.A_a - lam * np.eye(N), sys.B2]), compute_uv=False)[-1]
            if smin <= 1e-8 * scale:
                bad.append(complex(lam))
    return bad


def _check_point(sys: TrackingSystem, cfg: SynthesisConfig, point: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """(reason the point is unusable or "", LMI checks): every LMI verified, well-conditioned X, Hurwitz loop."""
    checks = verify_point(sys, cfg, point)
    failed = [
        f"{k} (worst eigenvalue {v['value']:.3g}, limit {v['limit']:.3g})" for k, v in checks.items() if not v["passed"]
    ]
    if failed:
        return "LMI residuals fail at the returned point: " + "; ".join(failed), checks
    X = sym(point["X"])
    ev = np.linalg.eigvalsh(X)
    if ev.max() / ev.min() > MAX_COND_X:
        return f"X is ill-conditioned (cond {ev.max() / ev.min():.3g} > {MAX_COND_X:.0e})", checks
    K = point["W"] @ spd_inverse(X)
    a = np.linalg.eigvals(sys.A_a + sys.B2 @ K).real.max()
    if not a < 0.0:
        return f"closed loop A_a + B2 K is not Hurwitz (max real part {a:.3g})", checks
    return "", checks


class _OutOfTimeError(Exception):
    """The search's time budget ran out before the next solve."""


@dataclass
class _Search:
    """Book-keeping shared by the solves of one synthesis run."""

    prob: _Problem
    sys: TrackingSystem
    cfg: SynthesisConfig
    deadline: float
    solves: int = 0
    last_solve_s: float = 0.0
    _started: float = 0.0

    def check_time(self) -> None:
        """Raise before a solve that would (judging by the last one) end past the deadline."""
        now = time.perf_counter()
        if self._started:
            self.last_solve_s = now - self._started
        if now + self.last_solve_s > self.deadline:
            raise _OutOfTimeError
        self._started = now

    def solve_at(self, tau1: float, solvers: tuple[str, ...] | None = None) -> SynthesisResult:
        """Solve at one tau1 with each of ``solvers`` (default: the primary) until a point is verified."""
        cfg = self.cfg
        statuses: list[str] = []
        solvers = solvers or (cfg.solver,)
        for solver in solvers:
            self.check_time()
            self.solves += 1
            status, point = self.prob.solve(tau1, solver, self.deadline - time.perf_counter())
            if point is not None:
                problem, checks = _check_point(self.sys, cfg, point)
                if not problem:
                    return SynthesisResult(
                        status=Status.OPTIMAL,
                        reason="",
                        mode=cfg.mode,
                        K=point["W"] @ spd_inverse(point["X"]),
                        L=point["L"],
                        gamma=math.sqrt(point["g2"]),
                        tau1=tau1,
                        tau2=point["tau2"],
                        X=sym(point["X"]),
                        solver=solver,
                        solver_status="; ".join([*statuses, f"{solver}: {status}"]),
                        lmi_checks=checks,
                    )
                status = f"{status} but rejected: {problem}"
            statuses.append(f"{solver}: {status}")
            if status == "infeasible":  # a certificate of infeasibility: no fallback needed
                break
        return SynthesisResult(
            status=Status.NUMERICAL_FAILURE,
            reason=f"{cfg.mode} synthesis at tau1={tau1:.4g}: no verified point ({'; '.join(statuses)})",
            mode=cfg.mode,
            tau1=tau1,
            solver=solvers[-1],
            solver_status="; ".join(statuses),
        )

    def margin(self, tau1: float) -> float:
        """Phase-1 margin t* at tau1 (-inf if the phase-1 solve itself failed)."""
        self.check_time()
        self.solves += 1
        _, t = self.prob.margin(tau1, self.cfg.solver, self.deadline - time.perf_counter())
        return -math.inf if t is None else t

    def classify(self, failed: SynthesisResult, tau1: float) -> SynthesisResult:
        """Tell infeasible from numerical failure at one tau1 by the phase-1 margin."""
        t = self.margin(tau1)
        if math.isfinite(t) and t < LMI_MARGIN:
            return replace(
                failed,
                status=Status.INFEASIBLE,
                reason=f"{self.cfg.mode} synthesis at tau1={tau1:.4g}: infeasible, the largest strictness margin "
                f"of the LMIs is {t:.3g} < {LMI_MARGIN:g} (phase 1); {_ADVICE['infeasible']} ({failed.solver_status})",
            )
        what = f"strictly feasible (phase-1 margin {t:.3g})" if math.isfinite(t) else "phase 1 failed too"
        return replace(
            failed,
            reason=f"{self.cfg.mode} synthesis at tau1={tau1:.4g}: numerical failure, {what}; "
            f"{_ADVICE['numerical_failure']} ({failed.solver_status})",
        )


_ADVICE = {
    "infeasible": "smaller references (smaller reference_bounds), a smaller invariant_scale or lighter "
    "error/integral weights make it feasible",
    "numerical_failure": "the solver fails on this problem: try solver SCS, a fixed tau1 where phase 1 "
    "reports a positive margin, or weights closer to 1",
}


def _search_tau1(s: _Search) -> SynthesisResult:
    """Certified mode: the tau1 minimising gamma, by a log-spaced scan and scipy's bounded Brent search.

    The scan (primary solver, verified points) brackets the best feasible tau1; ``minimize_scalar``
    then minimises gamma on log(tau1) between its neighbours.  With no verified scan point the
    phase-1 margin t*(tau1) is scanned and maximised instead: below LMI_MARGIN everywhere tried
    means infeasible; above it with no verified SDP point (fallback solvers included) means
    numerical failure.  Every solve respects the time budget.
    """
    from scipy.optimize import minimize_scalar

    cfg = s.cfg
    lo, hi = (math.log(v) for v in cfg.tau1_range)
    grid = np.linspace(lo, hi, cfg.tau1_scan_points)
    results: dict[float, SynthesisResult] = {}
    evals: list[tuple[float, float]] = []
    margins: list[tuple[float, float]] = []

    def gamma_at(x: float) -> float:
        g = s.solve_at(math.exp(x))
        results[x] = g
        evals.append((math.exp(x), g.gamma if g.ok else math.inf))
        return g.gamma if g.ok else math.sqrt(G2_MAX)  # finite penalty: Brent needs comparable numbers

    def margin_at(x: float) -> float:
        t = s.margin(math.exp(x))
        margins.append((math.exp(x), t))
        return t

    def span(idx: list[int]) -> tuple[float, float]:
        return float(grid[max(min(idx) - 1, 0)]), float(grid[min(max(idx) + 1, grid.size - 1)])

    outcome = ""
    try:
        scan = [gamma_at(float(x)) for x in grid]
        feasible = [i for i, x in enumerate(grid) if results[float(x)].ok]
        if feasible:
            minimize_scalar(
                gamma_at,
                bounds=span([int(np.argmin(scan))]),
                method="bounded",
                options={"xatol": 0.1, "maxiter": cfg.search_iterations},  # gamma is flat near its minimum
            )
        else:
            margin_scan = [margin_at(float(x)) for x in grid]
            outcome = "infeasible"  # on the scan; the refinement below may still find a margin
            res = minimize_scalar(
                lambda x: -max(margin_at(x), -1e3),
                bounds=span([int(np.argmax(margin_scan))]),
                method="bounded",
                options={"xatol": 0.05, "maxiter": cfg.search_iterations},
            )
            if -float(res.fun) >= LMI_MARGIN:
                outcome = "numerical_failure"
                gamma_at(float(res.x))
                if not results[float(res.x)].ok:  # the fallbacks, at the best-margin tau1 only
                    results[float(res.x)] = s.solve_at(math.exp(float(res.x)), cfg.fallback_solvers)
    except _OutOfTimeError:
        outcome = outcome or "out_of_time"
    # a search the budget cut short still returns its best verified point, but says that gamma may not be minimal
    extra = {"tau1_search": evals, "phase1_margins": margins, "tau1_search_cut_by_budget": outcome == "out_of_time"}
    ok = [x for x, g in results.items() if g.ok]
    if ok:
        return results[min(ok, key=lambda x: results[x].gamma)].reported(**extra)
    rng = f"tau1 in [{cfg.tau1_range[0]:g}, {cfg.tau1_range[1]:g}]"
    t_best, tau_best = max(((t, tau) for tau, t in margins), default=(-math.inf, math.nan))
    if outcome == "infeasible" and t_best >= LMI_MARGIN:
        outcome = "numerical_failure"
    if outcome == "infeasible":
        why = (
            f"infeasible at each of the {len(margins)} tau1 tried in [{cfg.tau1_range[0]:g}, {cfg.tau1_range[1]:g}]: "
            f"the largest strictness margin of the LMIs is {t_best:.3g} < {LMI_MARGIN:g} (phase 1, at tau1="
            f"{tau_best:.4g}); {_ADVICE['infeasible']}"
        )
    elif outcome == "out_of_time":
        why = f"gave up after the {cfg.time_budget_s:g} s budget with no verified point for {rng}"
    else:
        why = (
            f"numerical failure: the LMIs are strictly feasible (phase-1 margin {t_best:.3g} at tau1="
            f"{tau_best:.4g}) but no solver returned a verified point; {_ADVICE['numerical_failure']}"
        )
    status = "infeasible" if outcome == "infeasible" else "numerical_failure"
    last = list(results.values())
    return SynthesisResult(
        status=status,
        reason=f"certified synthesis: {why}",
        mode=cfg.mode,
        tau1=tau_best if math.isfinite(t_best) else None,
        solver=cfg.solver,
        solver_status="; ".join(g.solver_status for g in last[-3:]),
        report=extra,
    )


def output_scale(sys: TrackingSystem) -> float:
    """Divisor s of the performance output z solved for in certified mode: ``max(1, largest |entry| of [C D1 D2])``.

    The certified SDP is solved for ``z / s`` (C, D1, D2 divided by s), whose L2 gain is ``gamma / s``
    for the same K, L; the invariance and saturation LMIs do not contain z.  This is not only a
    preconditioning: the bounded-real storage function becomes ``s^2 x^T P x`` while ``P = X^-1``
    still defines the invariant ellipsoid, an equally sound common-X condition that decouples the
    gain level from the ellipsoid (at W_e = 100 the s = 1 problem has a negative phase-1 margin with
    both Clarabel and SCS).  Unit weights give s = 1: the SDP is unchanged.
    """
    return max(1.0, float(np.abs(np.hstack([sys.C, sys.D1, sys.D2])).max()))


def synthesize(sys: TrackingSystem, cfg: SynthesisConfig) -> SynthesisResult:
    """Run the SDP of ``cfg.mode`` on the augmented system and verify the point it returns.

    Parameters
    ----------
    sys : TrackingSystem
        Augmented plant (eq. 2-3).
    cfg : SynthesisConfig
        Validated here; a bad field raises ConfigError.

    Returns
    -------
    SynthesisResult
        ``status`` "optimal" (a point whose every LMI was re-evaluated and holds with the margin,
        Hurwitz closed loop), "infeasible" (the phase-1 margin is below LMI_MARGIN, or PBH) or
        "numerical_failure"; ``reason`` is one line.  Deterministic: the same input gives the same
        gains.  :func:`heli_lmi_ros.pipeline.run_synthesis` turns "optimal" into "certified" or
        "uncertified" from the independent certificates.
    """
    cfg = cfg.validated(sys.p)
    bad = unstabilisable_modes(sys)
    if bad:
        modes = ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in bad)
        return SynthesisResult(
            status=Status.INFEASIBLE,
            mode=cfg.mode,
            solver="PBH test",
            reason=f"(A_a, B2) is not stabilisable: no input moves the eigenvalue(s) {modes}; "
            "check the model's control derivatives and the tracked states",
        )
    t0 = time.perf_counter()
    scale = output_scale(sys) if cfg.mode == "certified" else 1.0
    solved = sys if scale == 1.0 else replace(sys, C=sys.C / scale, D1=sys.D1 / scale, D2=sys.D2 / scale)
    prob = _Problem(solved, cfg)
    build_time = time.perf_counter() - t0
    s = _Search(prob, solved, cfg, deadline=t0 + cfg.time_budget_s)
    if cfg.tau1 is not None:
        gains = s.solve_at(cfg.tau1)
        try:
            if not gains.ok:  # classify first: an infeasible problem needs no fallback solver
                gains = s.classify(gains, cfg.tau1)
                if gains.status != "infeasible" and cfg.fallback_solvers:
                    retry = s.solve_at(cfg.tau1, cfg.fallback_solvers)
                    gains = (
                        retry
                        if retry.ok
                        else replace(gains, solver_status=f"{gains.solver_status}; {retry.solver_status}")
                    )
        except _OutOfTimeError:
            gains = replace(gains, reason=f"{gains.reason}; gave up after the {cfg.time_budget_s:g} s budget")
    else:
        gains = _search_tau1(s)
    report = {
        "output_scale": scale,
        "build_time_s": build_time,
        "invariant_scale": cfg.invariant_scale if cfg.mode == "certified" else None,
        "lambda_split": cfg.lambda_split if cfg.mode == "certified" else None,
    }
    if "tau1_search" in gains.report:  # scale times each gamma tried, as gamma itself
        report["tau1_search"] = [(tau1, g * scale) for tau1, g in gains.report["tau1_search"]]
    return replace(
        gains.reported(**report),
        gamma=None if gains.gamma is None else gains.gamma * scale,  # the L2 gain of z is scale times that of z / s
        solves=s.solves,
        solve_time_s=time.perf_counter() - t0,
    )
