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

    ``tau1`` enters bilinearly; it is searched by golden section on ``log(tau1)``.  The
    saturation claim for the paper's reference set itself (steps with ``c^T R c <= 1``
    through the reference models) is then certified exactly by :mod:`heli_lmi_ros.certify`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.tracking import TrackingSystem

MODES = ("paper", "certified")
#: Strictness margin of every "< 0" / "> 0": well above Clarabel's default 1e-8 feasibility
#: tolerance, so a returned point satisfies the strict inequality, not only its closure.
LMI_MARGIN = 1e-6
#: Per-solver options: SCS is only the fallback, so its iteration budget is bounded (about 10 s here).
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {"SCS": {"max_iters": 20000}}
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
    golden_iterations: int = 8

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
        if not 1 <= self.golden_iterations <= 50:
            raise ConfigError(f"'golden_iterations' must be in [1, 50], got {self.golden_iterations!r}")
        installed = _installed_solvers()
        for name in (self.solver, *self.fallback_solvers):
            if name.upper() not in installed:
                raise ConfigError(f"'solver' {name!r} is not installed; installed SDP solvers: {sorted(installed)}")
        return replace(
            self, R=R, solver=self.solver.upper(), fallback_solvers=tuple(s.upper() for s in self.fallback_solvers)
        )


@dataclass
class Gains:
    """Result of a synthesis run.

    Attributes
    ----------
    status : {"optimal", "infeasible", "numerical_failure"}
    reason : str
        One line a user can act on ("" when optimal).
    mode : str
    K : ndarray, shape (m, n+p) or None
        State feedback on ``x_a`` (eq. 4).
    L : ndarray, shape (m, p) or None
        Reference feedforward (eq. 4).
    gamma : float or None
        The SDP's L2-gain level.
    tau1, tau2 : float or None
    X : ndarray, shape (n+p, n+p) or None
        ``P^-1``; the Lyapunov matrix is ``P = X^-1``.
    solver : str
        Solver that produced the point (or the last one tried).
    solver_status : str
        The solver's own status word(s).
    solve_time_s : float
        Wall time of all SDP solves, s.
    solves : int
        Number of SDPs solved (the tau1 search counts each).
    """

    status: str
    reason: str
    mode: str
    K: np.ndarray | None = None
    L: np.ndarray | None = None
    gamma: float | None = None
    tau1: float | None = None
    tau2: float | None = None
    X: np.ndarray | None = None
    solver: str = ""
    solver_status: str = ""
    solve_time_s: float = 0.0
    solves: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "optimal"

    @property
    def P(self) -> np.ndarray | None:
        """The Lyapunov matrix ``P = X^-1`` (eq. 8), computed from a Cholesky factor."""
        return None if self.X is None else _spd_inverse(self.X)


def paper_R() -> np.ndarray:
    """R of eq. 25: ``|u| <= 10 m/s, |v| <= 4 m/s, |w| <= 4 m/s, |psi| <= pi/4 rad``."""
    return np.diag([1 / 10**2, 1 / 4**2, 1 / 4**2, 1 / (math.pi / 4) ** 2])


def _installed_solvers() -> set[str]:
    import cvxpy as cp

    return {s.upper() for s in cp.installed_solvers()}


def _spd_inverse(X: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive definite matrix via Cholesky (stable, exactly symmetric)."""
    from scipy.linalg import cho_factor, cho_solve

    c = cho_factor((X + X.T) / 2.0)
    Xi = cho_solve(c, np.eye(X.shape[0]))
    return (Xi + Xi.T) / 2.0


def _sym(M: Any) -> Any:
    return (M + M.T) / 2


class _Problem:
    """One SDP built once with cvxpy Parameters, so the tau1 search only re-solves."""

    def __init__(self, sys: TrackingSystem, cfg: SynthesisConfig) -> None:
        import cvxpy as cp

        N, p, m, nz = sys.A_a.shape[0], sys.p, sys.m, sys.C.shape[0]
        eps = LMI_MARGIN
        self.X = X = cp.Variable((N, N), symmetric=True)
        self.W = W = cp.Variable((m, N))
        self.L = L = cp.Variable((m, p))
        self.g2 = g2 = cp.Variable(nonneg=True)
        self.tau1 = tau1 = cp.Parameter(nonneg=True)
        self.tau2 = None
        AX = sys.A_a @ X + sys.B2 @ W
        Bc = sys.B1 + sys.B2 @ L  # eq. 5
        Cz = sys.C @ X + sys.D2 @ W
        Dz = sys.D1 + sys.D2 @ L
        R = cfg.R
        cons = [X >> eps * np.eye(N)]
        if cfg.mode == "paper":
            self.tau2 = tau2 = cp.Variable(nonneg=True)
            M23 = cp.bmat(
                [
                    [AX + AX.T + tau1 * X, Bc, Cz.T],
                    [Bc.T, -g2 * np.eye(p) - tau2 * R, Dz.T],
                    [Cz, Dz, -np.eye(nz)],
                ]
            )  # eq. 23
            M24 = cp.bmat([[X, np.zeros((N, p)), W.T], [np.zeros((p, N)), R, L.T], [W, L, np.eye(m)]])  # eq. 24
            cons += [_sym(M23) << -eps * np.eye(N + p + nz), _sym(M24) >> eps * np.eye(N + p + m)]
            cons += [tau2 <= tau1 - eps]  # eq. 11
        else:
            brl = cp.bmat([[AX + AX.T, Bc, Cz.T], [Bc.T, -g2 * np.eye(p), Dz.T], [Cz, Dz, -np.eye(nz)]])
            R_inv = R / cfg.invariant_scale**2
            inv = cp.bmat([[AX + AX.T + tau1 * X, Bc], [Bc.T, -tau1 * R_inv]])
            cons += [_sym(brl) << -eps * np.eye(N + p + nz), _sym(inv) << 0]
            lam = cfg.lambda_split
            for i in range(m):
                w_i, l_i = W[i : i + 1, :], L[i : i + 1, :]
                sat = cp.bmat(
                    [
                        [lam * X, np.zeros((N, p)), w_i.T],
                        [np.zeros((p, N)), (1 - lam) * R_inv, l_i.T],
                        [w_i, l_i, np.ones((1, 1))],
                    ]
                )
                cons.append(_sym(sat) >> 0)
        self.problem = cp.Problem(cp.Minimize(g2), cons)

    def solve(self, tau1: float, solver: str) -> tuple[str, dict[str, Any] | None]:
        """Solve at ``tau1``; returns (solver status, point or None)."""
        import cvxpy as cp

        self.tau1.value = tau1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.problem.solve(solver=solver, **SOLVER_OPTIONS.get(solver, {}))
            except cp.error.SolverError as exc:
                return f"solver_error: {str(exc).splitlines()[0]}", None
        status = str(self.problem.status)
        if self.X.value is None or status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return status, None
        point = {
            "X": self.X.value.copy(),
            "W": self.W.value.copy(),
            "L": self.L.value.copy(),
            "g2": float(self.g2.value),
        }
        point["tau2"] = float(self.tau2.value) if self.tau2 is not None else tau1
        return status, point


def unstabilisable_modes(sys: TrackingSystem, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A_a with Re >= 0 that B2 cannot move (PBH test); empty if (A_a, B2) is stabilisable."""
    N = sys.A_a.shape[0]
    scale = max(1.0, np.linalg.norm(np.hstack([sys.A_a, sys.B2]), 2))
    bad = []
    for lam in np.linalg.eigvals(sys.A_a):
        if lam.real >= -tol * scale:
            smin = np.linalg.svd(np.hstack([sys.A_a - lam * np.eye(N), sys.B2]), compute_uv=False)[-1]
            if smin <= 1e-8 * scale:
                bad.append(complex(lam))
    return bad


def _check_point(sys: TrackingSystem, point: dict[str, Any]) -> str:
    """Reason the point is unusable, or "" (Hurwitz closed loop, well-conditioned X)."""
    X = (point["X"] + point["X"].T) / 2.0
    ev = np.linalg.eigvalsh(X)
    if ev.min() <= 0.0:
        return f"X is not positive definite (min eigenvalue {ev.min():.3g})"
    if ev.max() / ev.min() > MAX_COND_X:
        return f"X is ill-conditioned (cond {ev.max() / ev.min():.3g} > {MAX_COND_X:.0e})"
    K = point["W"] @ _spd_inverse(X)
    a = np.linalg.eigvals(sys.A_a + sys.B2 @ K).real.max()
    if not a < 0.0:
        return f"closed loop A_a + B2 K is not Hurwitz (max real part {a:.3g})"
    return ""


def _solve_at(prob: _Problem, sys: TrackingSystem, cfg: SynthesisConfig, tau1: float) -> tuple[Gains, int]:
    """Solve at one tau1 with the primary solver, then the fallbacks if it failed numerically."""
    statuses: list[str] = []
    solves = 0
    last_solver = cfg.solver
    infeasible_votes = 0
    for solver in (cfg.solver, *cfg.fallback_solvers):
        last_solver = solver
        solves += 1
        status, point = prob.solve(tau1, solver)
        if point is not None:
            problem = _check_point(sys, point)
            if not problem:
                K = point["W"] @ _spd_inverse(point["X"])
                gains = Gains(
                    status="optimal",
                    reason="",
                    mode=cfg.mode,
                    K=K,
                    L=point["L"],
                    gamma=math.sqrt(point["g2"]),
                    tau1=tau1,
                    tau2=point["tau2"],
                    X=(point["X"] + point["X"].T) / 2.0,
                    solver=solver,
                    solver_status="; ".join([*statuses, f"{solver}: {status}"]),
                )
                return gains, solves
            status = f"{status} but rejected: {problem}"
        if status.startswith("infeasible"):
            infeasible_votes += 1
            if status == "infeasible":  # a certificate of infeasibility: no fallback needed
                statuses.append(f"{solver}: {status}")
                break
        statuses.append(f"{solver}: {status}")
    if infeasible_votes:
        outcome, why = "infeasible", "the LMIs have no solution"
    else:
        outcome, why = "numerical_failure", "every solver failed or returned an unusable point"
    reason = f"{cfg.mode} synthesis at tau1={tau1:.4g}: {why} ({'; '.join(statuses)})"
    return Gains(
        status=outcome, reason=reason, mode=cfg.mode, tau1=tau1, solver=last_solver, solver_status="; ".join(statuses)
    ), solves


def golden_section(f: Callable[[float], float], lo: float, hi: float, iterations: int) -> list[tuple[float, float]]:
    """Golden-section search of ``f`` on ``[lo, hi]``; returns every (x, f(x)) evaluated."""
    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - inv_phi * (b - a), a + inv_phi * (b - a)
    evals = [(c, f(c)), (d, f(d))]
    fc, fd = evals[0][1], evals[1][1]
    for _ in range(iterations):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - inv_phi * (b - a)
            fc = f(c)
            evals.append((c, fc))
        else:
            a, c, fc = c, d, fd
            d = a + inv_phi * (b - a)
            fd = f(d)
            evals.append((d, fd))
    return evals


def synthesize(sys: TrackingSystem, cfg: SynthesisConfig) -> Gains:
    """Run the SDP of ``cfg.mode`` on the augmented system.

    Parameters
    ----------
    sys : TrackingSystem
        Augmented plant (eq. 2-3).
    cfg : SynthesisConfig
        Validated here; a bad field raises ConfigError.

    Returns
    -------
    Gains
        ``status`` tells optimal, infeasible and numerical failure apart; ``reason`` is one
        line.  Deterministic: the same input gives the same gains.
    """
    cfg = cfg.validated(sys.p)
    bad = unstabilisable_modes(sys)
    if bad:
        modes = ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in bad)
        return Gains(
            status="infeasible",
            mode=cfg.mode,
            solver="PBH test",
            reason=f"(A_a, B2) is not stabilisable: no input moves the eigenvalue(s) {modes}; "
            "check the model's control derivatives and the tracked states",
        )
    t0 = time.perf_counter()
    prob = _Problem(sys, cfg)
    build_time = time.perf_counter() - t0
    total_solves = 0
    if cfg.tau1 is not None:
        gains, total_solves = _solve_at(prob, sys, cfg, cfg.tau1)
    else:
        results: dict[float, Gains] = {}

        def objective(log_tau: float) -> float:
            nonlocal total_solves
            g, n = _solve_at(prob, sys, cfg, math.exp(log_tau))
            total_solves += n
            results[log_tau] = g
            return g.gamma if g.ok else math.inf

        lo, hi = (math.log(v) for v in cfg.tau1_range)
        evals = golden_section(objective, lo, hi, cfg.golden_iterations)
        ok = [x for x, v in evals if math.isfinite(v)]
        if ok:
            gains = results[min(ok, key=lambda x: results[x].gamma)]
        else:
            failed = [results[x] for x, _ in evals]
            statuses = {g.status for g in failed}
            outcome = "infeasible" if statuses == {"infeasible"} else "numerical_failure"
            gains = replace(
                failed[0],
                status=outcome,
                reason=(
                    f"certified synthesis: no tau1 in [{cfg.tau1_range[0]:g}, {cfg.tau1_range[1]:g}] gave usable gains "
                    f"({outcome}); try a smaller invariant_scale or larger R entries (smaller references). "
                    f"First attempt: {failed[0].reason}"
                ),
            )
        gains.extra["tau1_search"] = [(math.exp(x), v) for x, v in evals]
    gains.solves = total_solves
    gains.solve_time_s = time.perf_counter() - t0
    gains.extra["build_time_s"] = build_time
    gains.extra["invariant_scale"] = cfg.invariant_scale if cfg.mode == "certified" else None
    gains.extra["lambda_split"] = cfg.lambda_split if cfg.mode == "certified" else None
    return gains
