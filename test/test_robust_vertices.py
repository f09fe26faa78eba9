"""Vertex certificates and the common-Lyapunov check on one-state plants with hand-set gains (no synthesis).

The plant ``x' = a x + b u`` with its tracking integral ``xi' = r - x`` and ``u = k xi`` closes to
``[[a, b k], [-1, 0]]``: characteristic polynomial ``s^2 - a s + b k``, so every vertex's eigenvalues,
its H-inf norm (python-control) and its step response (scipy) have referees outside the package.
The tests solve small SDPs (common_lyapunov, Clarabel), but no synthesis.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from models import scalar_tracking_system

from heli_lmi_ros.certify import vertices
from heli_lmi_ros.certify.continuous import step_set_worst_case, step_set_worst_cases
from heli_lmi_ros.certify.vertices import (
    augmented,
    certify_vertices,
    common_lyapunov,
    step_set_at,
    step_sets_at,
    vertex_rates,
    vertex_system,
)
from heli_lmi_ros.core.augmentation import TrackingSystem, augment
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.design.robust_checks import decay_lmi_eigs, robust_certificates, tracking_costs, vertex_checks
from heli_lmi_ros.design.tracking import TrackingConfig
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.uncertainty import from_params
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

pytestmark = pytest.mark.slow

K = np.array([[0.0, 1.0]])
L = np.zeros((1, 1))
OMEGA = np.array([2.0])
#: Vertices (a, b): closed-loop eigenvalues -0.25 +- 0.97j and -0.5 +- 1.32j, with a common Lyapunov matrix.
PAIR = ((-0.5, 1.0), (-1.0, 2.0))


def _system(a: float, b: float) -> TrackingSystem:
    """Build the one-state tracking system of eq. 2-3 (W_e = W_i = 1, no control weight)."""
    return scalar_tracking_system(np.array([[a, 0.0], [-1.0, 0.0]]), b)


def _model(a: float, b: float) -> HeliModel:
    return HeliModel(name=f"a={a:g},b={b:g}", A=np.array([[a]]), B=np.array([[b]]), params={}, g=9.81)


def _cl(a: float, b: float) -> np.ndarray:
    return np.array([[a, b * K[0, 1]], [-1.0, 0.0]])


def _hinf(a: float, b: float) -> float:
    """||T_rz||_inf of the vertex by python-control (z = [r - x, xi])."""
    sys = control.ss(_cl(a, b), [[0.0], [1.0]], [[-1.0, 0.0], [0.0, 1.0]], [[1.0], [0.0]])
    return float(control.linfnorm(sys)[0])


def _step_peak(a: float, b: float, R: float) -> float:
    """Dense-grid ``max_t |u(t)|`` for the step target ``c = R^-1/2`` through the reference model (scipy)."""
    A_r, B_r, C_r = state_space(OMEGA)
    F = np.block([[_cl(a, b), np.array([[0.0], [1.0]]) @ C_r], [np.zeros((2, 2)), A_r]])
    G = np.vstack([np.zeros((2, 1)), B_r])
    t = np.linspace(0.0, 40.0, 100_001)
    _, y = scipy.signal.step((F, G, np.hstack([K, np.zeros((1, 2))]), np.zeros((1, 1))), T=t)
    return float(np.abs(y).max()) / math.sqrt(R)


def _report(pair, R: float = 1.0, gamma: float | None = None) -> dict:
    return certify_vertices(_system(*pair[0]), K, L, np.array([[R]]), OMEGA, [_model(*v) for v in pair], gamma)


def test_augmented_and_vertex_system_replace_only_the_plant_block():
    design = build_design(validate({"design": "hinf", **IDEAL_PARAMS}))
    v = from_params(validate({"uncertainty_bounds": [0.2]}), design.model).vertices()[37]
    ref = augment(v, design.system.tracked)
    sys_v = vertex_system(design.system, v)
    for name in ("A_a", "B1", "B2", "C", "D1", "D2", "C_t"):
        np.testing.assert_array_equal(getattr(sys_v, name), getattr(ref, name), err_msg=name)
    before = design.system.A_a.copy()
    A_a, B2 = augmented(design.system, np.stack([v.A, design.model.A]), np.stack([v.B, design.model.B]))
    assert A_a.shape == (2, *ref.A_a.shape) and B2.shape == (2, *ref.B2.shape)
    np.testing.assert_array_equal(A_a[0], ref.A_a)
    np.testing.assert_array_equal(B2[0], ref.B2)
    np.testing.assert_array_equal(A_a[1], design.system.A_a)
    np.testing.assert_array_equal(B2[1], design.system.B2)
    np.testing.assert_array_equal(design.system.A_a, before)


def test_each_vertex_row_matches_its_referees_and_the_worst_vertex_is_named():
    rep = _report(PAIR)
    assert rep["vertex_count"] == 2 and [r["name"] for r in rep["vertices"]] == ["a=-0.5,b=1", "a=-1,b=2"]
    for row, (a, b) in zip(rep["vertices"], PAIR, strict=True):
        # roots of s^2 - a s + b: real part a / 2 (both vertices are underdamped)
        assert row["max_real_eig"] == pytest.approx(a / 2.0, rel=1e-12)
        assert row["hinf_norm"] == pytest.approx(_hinf(a, b), rel=1e-6)
        # the rigorous bound lies above the dense-grid peak, and within the grids' curvature error of it
        (bound,) = row["step_set_bound"]
        peak = _step_peak(a, b, 1.0)
        assert peak <= bound <= peak * (1 + 1e-4)
        assert row["passed"]
    rows = rep["vertices"]
    for key, value in (
        ("max_real_eig", lambda r: r["max_real_eig"]),
        ("hinf_norm", lambda r: r["hinf_norm"]),
        ("step_set_bound", lambda r: r["step_set_bound"][0]),
    ):
        k = int(np.argmax([value(r) for r in rows]))
        assert rep["worst"][key] == {"vertex": k, "name": rows[k]["name"], "value": value(rows[k])}, key
    assert rep["quadratic_stability"]["holds"] and rep["all_passed"]
    assert rep["criteria"] == (
        "every vertex Hurwitz, ||T_rz||_inf finite, step-set worst |u_i| <= 1; a common Lyapunov matrix for the hull"
    )


def test_a_vertex_just_over_the_step_limit_fails():
    # u is linear in the step target: scaling R by s^2 scales every bound by 1/s exactly
    worst = max(_report(PAIR)["vertices"][k]["step_set_bound"][0] for k in range(2))
    for excess, passes in ((1e-3, False), (-1e-3, True)):
        rep = _report(PAIR, R=(worst / (1.0 + excess)) ** 2)
        assert max(r["step_set_bound"][0] for r in rep["vertices"]) == pytest.approx(1.0 + excess, rel=1e-9)
        assert rep["all_passed"] is passes and rep["vertices"][0]["passed"] is passes


def test_gamma_is_met_within_the_hinf_tolerance_only():
    norms = [_hinf(*v) for v in PAIR]
    k = int(np.argmax(norms))
    for factor, passes in ((1.0 + 0.5e-6, True), (1.0 + 2e-6, False)):
        gamma = norms[k] / factor
        rep = _report(PAIR, gamma=gamma)
        assert rep["vertices"][k]["passed"] is passes and rep["vertices"][1 - k]["passed"]
        assert rep["all_passed"] is passes
        assert rep["criteria"] == (
            f"every vertex Hurwitz, ||T_rz||_inf finite and <= gamma = {gamma:.6g}, step-set worst |u_i| <= 1; "
            "a common Lyapunov matrix for the hull"
        )


def test_a_marginal_vertex_has_no_norm_or_bound():
    # u = 0: the integral's eigenvalue is exactly 0 (a triangular closed loop)
    rep = certify_vertices(_system(*PAIR[0]), np.zeros((1, 2)), L, np.eye(1), OMEGA, [_model(*PAIR[0])])
    (row,) = rep["vertices"]
    assert row["max_real_eig"] == 0.0 and row["hinf_norm"] == math.inf and row["step_set_bound"] == [math.inf]
    assert not row["passed"] and not rep["all_passed"]


def test_a_vertex_exactly_on_the_gamma_limit_passes():
    # the gamma with gamma (1 + 1e-6) == ||T_rz||_inf in floating point, and its neighbour below
    v = PAIR[0]
    h = _report((v,))["vertices"][0]["hinf_norm"]
    gamma = h / (1.0 + 1e-6)
    while gamma * (1.0 + 1e-6) != h:
        gamma = np.nextafter(gamma, math.inf if gamma * (1.0 + 1e-6) < h else -math.inf)
    assert _report((v,), gamma=gamma)["vertices"][0]["passed"]
    below = np.nextafter(gamma, 0.0)
    assert below * (1.0 + 1e-6) < h and not _report((v,), gamma=below)["vertices"][0]["passed"]


def test_an_unstable_vertex_has_no_norm_or_bound_and_fails_the_set():
    pair = (PAIR[0], (-0.5, -1.0))  # s^2 + 0.5 s - 1: a positive root
    rep = _report(pair)
    row = rep["vertices"][1]
    assert row["max_real_eig"] == pytest.approx((-0.5 + math.sqrt(4.25)) / 2.0, rel=1e-12)
    assert row["hinf_norm"] == math.inf and row["step_set_bound"] == [math.inf] and not row["passed"]
    assert rep["worst"]["max_real_eig"]["vertex"] == 1 and rep["worst"]["step_set_bound"]["value"] == math.inf
    assert not rep["quadratic_stability"]["holds"] and not rep["all_passed"]


def _no_common_lyapunov_pair(A1: np.ndarray, A2: np.ndarray) -> bool:
    """Shorten and Narendra's test for 2x2 Hurwitz pairs: some ``l A1 + (1 - l) A2^-1`` is not Hurwitz."""
    A2i = np.linalg.inv(A2)
    return any(np.linalg.eigvals(w * A1 + (1 - w) * A2i).real.max() >= 0.0 for w in np.linspace(0.0, 1.0, 1001))


def test_hurwitz_vertices_without_a_common_lyapunov_matrix_fail_the_set():
    pair = (PAIR[0], (-0.5, 30.0))  # the same damping term, very different stiffness
    assert _no_common_lyapunov_pair(_cl(*pair[0]), _cl(*pair[1]))
    rep = _report(pair, R=100.0)
    assert all(r["passed"] for r in rep["vertices"])
    qs = rep["quadratic_stability"]
    assert not qs["holds"] and not rep["all_passed"]
    assert qs["decay_rate"] is None and qs["cond_P"] is None and qs["decay_rate_upper"] == pytest.approx(0.25)
    assert qs["reason"] == f"no re-checked common P ({qs['solver_status']})"
    assert qs["solver_status"] in ("infeasible", "infeasible_inaccurate")


def test_decay_rate_is_the_generalised_eigenvalue_bound(rng):
    A = [rng.standard_normal((3, 3)) - 3.0 * np.eye(3) for _ in range(2)]
    M = rng.standard_normal((3, 3))
    P = M @ M.T + 0.5 * np.eye(3)
    # the largest l with He(P A_v) <= -2 l P: scipy's generalised symmetric eigenvalues
    ref = [-scipy.linalg.eigh(A_v.T @ P + P @ A_v, P, eigvals_only=True).max() / 2.0 for A_v in A]
    np.testing.assert_allclose(vertex_rates(P, np.stack(A)), ref, rtol=1e-10)
    skew = np.triu(M, 1) - np.triu(M, 1).T
    np.testing.assert_allclose(vertex_rates(P + skew, np.stack(A)), ref, rtol=1e-10)  # the symmetric part counts
    assert vertex_rates(-P, np.stack(A)) is None


def test_a_normal_vertex_pair_has_the_scalar_lyapunov_matrix():
    # A_v = -eps I + skew: the first SDP's unique optimum is P = I / (2 eps) (trace argument), decay exactly eps
    eps = 0.1
    pair = [np.array([[-eps, 1.0], [-1.0, -eps]]), np.array([[-2 * eps, -2.0], [2.0, -2 * eps]])]
    qs = common_lyapunov(pair, iterations=0)
    assert qs["holds"] and qs["reason"] == "" and qs["solver_status"] == "optimal"
    assert qs["decay_rate"] == pytest.approx(eps, rel=1e-6) and qs["decay_rate_upper"] == pytest.approx(eps, rel=1e-12)
    assert qs["cond_P"] == pytest.approx(1.0, abs=1e-5)


def test_bisection_halves_the_gap_to_the_vertex_decay_rate():
    A = [np.array([[-1.0, 10.0], [0.0, -2.0]])]  # non-normal: the first SDP's P is far from the best rate 1
    first = common_lyapunov(A, iterations=0)["decay_rate"]
    assert first < 0.5
    tol = 1e-6  # the solver's feasibility tolerance on the LMI, relative to the rate 1
    for k in (1, 6):
        qs = common_lyapunov(A, iterations=k)
        assert 1.0 - (1.0 - first) / 2**k - tol <= qs["decay_rate"] <= 1.0 * (1 + 1e-9), k
        assert qs["decay_rate_upper"] == 1.0 and qs["cond_P"] > 1.0
    assert common_lyapunov(A) == common_lyapunov(A, iterations=6)


def test_a_solver_that_cannot_take_the_sdp_proves_nothing():
    qs = common_lyapunov([np.array([[-1.0]])], solver="OSQP")
    assert {k: qs[k] for k in ("holds", "reason", "decay_rate", "decay_rate_upper", "cond_P", "solver_status")} == {
        "holds": False,
        "reason": "no re-checked common P (solver_error)",
        "decay_rate": None,
        "decay_rate_upper": 1.0,
        "cond_P": None,
        "solver_status": "solver_error",
    }


def test_a_rate_below_the_margin_does_not_count():
    # diag(-1e-3, -5e-10): the solver's P is "optimal", but every P proves at most 5e-10 1/s, below the margin
    qs = common_lyapunov([np.diag([-1e-3, -5e-10])], iterations=0)
    assert qs["holds"] is False and qs["solver_status"] == "optimal" and qs["decay_rate"] is None
    assert common_lyapunov([np.array([[-1e-3]])], iterations=0)["decay_rate"] == pytest.approx(1e-3, rel=1e-9)


def test_the_first_sdp_minimises_the_condition_number_bound():
    # min t s.t. I <= P <= t I, He(P A) <= -I, solved here by SCS: the returned P has cond(P) <= t*
    import cvxpy as cp

    A = np.array([[-1.0, 10.0], [0.0, -2.0]])
    P, t = cp.Variable((2, 2), symmetric=True), cp.Variable()
    cp.Problem(cp.Minimize(t), [P >> np.eye(2), P << t * np.eye(2), A.T @ P + P @ A << -np.eye(2)]).solve(solver="SCS")
    qs = common_lyapunov([A], iterations=0)
    assert 1.0 < qs["cond_P"] <= t.value * (1 + 1e-3)  # SCS's accuracy


def _det_min(X: np.ndarray, Y: np.ndarray) -> float:
    """Exact ``min_{l in [0, 1]} det(l X + (1 - l) Y)`` of 2x2 matrices (the determinant is quadratic in l)."""
    c0, c1, c2 = np.polyfit([0.0, 0.5, 1.0], [np.linalg.det(w * X + (1 - w) * Y) for w in (0.0, 0.5, 1.0)], 2)[::-1]
    cands = [0.0, 1.0] + ([-c1 / (2 * c2)] if c2 > 0 and 0 < -c1 / (2 * c2) < 1 else [])
    return min(c0 + c1 * w + c2 * w * w for w in cands)


def _common_rate(A1: np.ndarray, A2: np.ndarray) -> float:
    """Best common-Lyapunov decay rate of a 2x2 pair, by bisection on Shorten and Narendra's exact test.

    ``A1 + a I`` and ``A2 + a I`` (Hurwitz) have a common P iff every ``l X + (1 - l) Y`` with
    (X, Y) = (A1, A2) or (A1, A2^-1), shifted, is Hurwitz: trace < 0 (linear in l) and det > 0 (quadratic).
    """
    lo, hi = 0.0, min(-np.linalg.eigvals(A).real.max() for A in (A1, A2))
    for _ in range(60):
        a = (lo + hi) / 2.0
        X, Y = A1 + a * np.eye(2), A2 + a * np.eye(2)
        ok = (
            np.trace(X) < 0
            and np.trace(np.linalg.inv(Y)) < 0
            and _det_min(X, Y) > 0
            and _det_min(X, np.linalg.inv(Y)) > 0
        )
        lo, hi = (a, hi) if ok else (lo, a)
    return lo


def test_the_bisection_approaches_the_hull_decay_rate():
    A1, A2 = _cl(*PAIR[0]), _cl(*PAIR[1])
    best = _common_rate(A1, A2)
    first = common_lyapunov([A1, A2], iterations=0)
    upper = first["decay_rate_upper"]
    assert best < 0.9 * upper  # the hull decays slower than either vertex: the bisection's hi must come down
    qs = common_lyapunov([A1, A2], iterations=6)
    tol = 1e-6  # the solver's feasibility tolerance
    assert best - (upper - first["decay_rate"]) / 2**6 - tol <= qs["decay_rate"] <= best + tol


def test_decay_lmi_eigs_are_those_of_the_hand_built_lmis():
    # X from a Lyapunov equation makes the decay LMI of the first vertex exactly -I; the second is evaluated by hand
    cfg = TrackingConfig(decay_rate=0.1, min_damping=0.3)
    R = np.array([[4.0]])
    systems = [_system(*v) for v in PAIR]
    Bw = systems[0].B1 / 2.0  # B1 R^-1/2
    A0 = _cl(*PAIR[0]) + 0.1 * np.eye(2)
    X = scipy.linalg.solve_continuous_lyapunov(A0, -(Bw @ Bw.T) - np.eye(2))
    eigs = decay_lmi_eigs(X, K, R, systems, cfg)
    ref = []
    for a, b in PAIR:
        M = (_cl(a, b) + 0.1 * np.eye(2)) @ X
        M0 = _cl(a, b) @ X
        s, c = math.sqrt(1 - 0.09), 0.3
        sector = np.block([[s * (M0 + M0.T), c * (M0 - M0.T)], [c * (M0.T - M0), s * (M0 + M0.T)]])
        ref.append(max(np.linalg.eigvalsh(M + M.T + Bw @ Bw.T).max(), np.linalg.eigvalsh(sector).max()))
    np.testing.assert_allclose(eigs, ref, rtol=1e-10, atol=1e-12)
    no_sector = decay_lmi_eigs(X, K, R, systems, TrackingConfig(decay_rate=0.1))
    assert no_sector[0] == pytest.approx(-1.0, rel=1e-10) and eigs[0] > 0.0  # this X is not in the sector
    np.testing.assert_array_equal(decay_lmi_eigs(X, K, R, systems[:1], cfg), eigs[:1])  # one system alone


def _step_cost(a: float, b: float, Lff: float, cfg: TrackingConfig) -> float:
    """Sum over the stage-2 grid t = dt, 2 dt, ... of dt (r - x)^2 for the unit step target (scipy, exact ZOH)."""
    A_r, B_r, C_r = state_space(OMEGA)
    Bcl = np.array([[b * Lff], [1.0]])
    F = np.block([[_cl(a, b), Bcl @ C_r], [np.zeros((2, 2)), A_r]])
    G = np.vstack([np.zeros((2, 1)), B_r])
    steps = round(cfg.horizon / cfg.dt)
    t = cfg.dt * np.arange(steps + 1)
    _, e = scipy.signal.step((F, G, np.hstack([[[-1.0, 0.0]], C_r]), np.zeros((1, 1))), T=t)
    return float(np.sum(e[1:] ** 2) * cfg.dt)


def test_tracking_costs_are_the_stage2_sums_of_each_system():
    cfg = TrackingConfig()
    Lff = np.array([[0.3]])
    systems = [_system(*v) for v in PAIR]
    costs = tracking_costs(systems, K, Lff, np.array([[2.5]]), OMEGA, cfg)  # p = 1: R^1/2 E R^-1/2 = E
    # scipy's step response is an ODE solution, the design's grid an exact ZOH of a step: equal to ~1e-9
    np.testing.assert_allclose(costs, [_step_cost(a, b, 0.3, cfg) for a, b in PAIR], rtol=1e-6)
    assert costs[0] != costs[1]


def test_vertex_checks_read_the_worst_vertex_and_the_common_lyapunov_matrix():
    ok = vertex_checks(_report(PAIR))
    rep = _report(PAIR)
    w = rep["worst"]
    assert ok == {
        "vertices_hurwitz": {
            "passed": True,
            "value": w["max_real_eig"]["value"],
            "limit": 0.0,
            "vertex": w["max_real_eig"]["name"],
        },
        "vertices_hinf_finite": {
            "passed": True,
            "value": w["hinf_norm"]["value"],
            "limit": math.inf,
            "vertex": w["hinf_norm"]["name"],
        },
        "vertices_step_set_saturation_free": {
            "passed": True,
            "value": w["step_set_bound"]["value"],
            "limit": 1.0,
            "vertex": w["step_set_bound"]["name"],
        },
        "quadratic_stability": {
            "passed": True,
            "value": rep["quadratic_stability"]["decay_rate"],
            "limit": 0.0,
            "vertex": "all (common P)",
        },
    }
    bad = vertex_checks(_report((PAIR[0], (-0.5, -1.0))))
    assert [k for k, c in bad.items() if not c["passed"]] == [
        "vertices_hurwitz",
        "vertices_hinf_finite",
        "vertices_step_set_saturation_free",
        "quadratic_stability",
    ]
    assert bad["quadratic_stability"]["value"] == 0.0 and bad["vertices_hurwitz"]["vertex"] == "a=-0.5,b=-1"


def test_vertex_checks_at_their_limits():
    # exactly on a limit: a zero real part is not Hurwitz, a step bound of exactly 1 is saturation-free
    def vc(eig: float, hinf: float, step: float) -> dict:
        worst = {
            k: {"vertex": 0, "name": "v", "value": x}
            for k, x in (("max_real_eig", eig), ("hinf_norm", hinf), ("step_set_bound", step))
        }
        return {"worst": worst, "quadratic_stability": {"holds": True, "decay_rate": 0.5}}

    edge = vertex_checks(vc(0.0, 3.0, 1.0))
    assert not edge["vertices_hurwitz"]["passed"] and edge["vertices_step_set_saturation_free"]["passed"]
    over = vertex_checks(vc(-1e-300, math.nan, 1.0 + 2**-52))
    assert over["vertices_hurwitz"]["passed"] and not over["vertices_step_set_saturation_free"]["passed"]
    assert not over["vertices_hinf_finite"]["passed"]


def test_robust_certificates_name_the_worst_tracking_vertex_and_the_failed_checks():
    cfg = TrackingConfig()
    nominal = _system(-0.75, 1.5)
    costs = {v: _step_cost(*v, 0.0, cfg) for v in PAIR}
    worst_cost = max(PAIR, key=costs.get)
    assert costs[PAIR[0]] != costs[PAIR[1]]
    for order in (PAIR, PAIR[::-1]):  # the worst vertex first, then last
        verts = [_model(*v) for v in order]
        vc, failed = robust_certificates(nominal, K, L, np.array([[1.0]]), OMEGA, verts, cfg)
        assert vc["tracking_cost"]["nominal"] == pytest.approx(_step_cost(-0.75, 1.5, 0.0, cfg), rel=1e-6)
        assert vc["tracking_cost"]["worst_vertex"] == pytest.approx(costs[worst_cost], rel=1e-6)
        assert vc["tracking_cost"]["worst_vertex_name"] == _model(*worst_cost).name
        assert failed == [] and vc["checks"] == vertex_checks(vc) and vc["all_passed"]
    # a step set 1.2 times too large fails at the worst vertex, with its value, limit and name
    worst = vc["worst"]["step_set_bound"]
    _, failed2 = robust_certificates(nominal, K, L, np.array([[(worst["value"] / 1.2) ** 2]]), OMEGA, verts, cfg)
    assert failed2 == [f"vertices_step_set_saturation_free (1.2 vs limit 1 at {worst['name']})"]


@pytest.fixture
def calls(monkeypatch):
    """Return the sizes of the batches the step-set memo computes, from an empty memo."""
    sizes = []

    def counted(systems, *args):
        sizes.append(len(systems))
        return step_set_worst_cases(systems, *args)

    monkeypatch.setattr(vertices, "step_set_worst_cases", counted)
    monkeypatch.setattr(vertices, "_STEP_SETS", {})
    return sizes


def test_step_set_at_computes_each_loop_once_and_keys_on_every_input(monkeypatch, calls):
    R = np.array([[1.0]])
    sys = _system(*PAIR[0])
    first = step_set_at(sys, K, L, R, OMEGA)
    assert step_set_at(sys, K.copy(), L.copy(), R.copy(), OMEGA.copy()) is first and calls == [1]
    np.testing.assert_array_equal(first.bound, step_set_worst_case(sys, K, L, R, OMEGA).bound)
    # a change in any input is a new loop: the plant, K, L, R, the bandwidths
    others = [(_system(*PAIR[1]), K, L, R, OMEGA), (sys, 1.5 * K, L, R, OMEGA), (sys, K, L + 0.1, R, OMEGA)]
    others += [(sys, K, L, 2.0 * R, OMEGA), (sys, K, L, R, 2.0 * OMEGA)]
    for args in others:
        assert step_set_at(*args).bound.tolist() == step_set_worst_case(*args).bound.tolist()
    assert calls == [1] * (1 + len(others))
    # full: the memo starts over rather than grow
    monkeypatch.setattr(vertices, "STEP_SET_MEMO", len(others) + 1)
    step_set_at(sys, K, L + 0.3, R, OMEGA)
    assert len(vertices._STEP_SETS) == 1


def test_step_sets_at_computes_the_unseen_loops_in_one_batch_and_keeps_their_order(monkeypatch, calls):
    R = np.array([[1.0]])
    a, b = (_system(*v) for v in PAIR)
    seen = step_set_at(b, K, L, R, OMEGA)
    got = step_sets_at([a, b, a], K, L, R, OMEGA)
    # b was remembered and a appears twice: one batch of the one loop not seen, each result in its place
    assert calls == [1, 1] and got[1] is seen and got[0] is got[2]
    assert got[0].bound.tolist() == step_set_worst_case(a, K, L, R, OMEGA).bound.tolist()
    # a batch larger than the memo is returned whole and the memo stays within its size
    monkeypatch.setattr(vertices, "STEP_SET_MEMO", 2)
    more = [_system(-0.5 - 0.1 * i, 1.0) for i in range(4)]
    assert [w.bound.tolist() for w in step_sets_at(more, K, L, R, OMEGA)] == [
        step_set_worst_case(s, K, L, R, OMEGA).bound.tolist() for s in more
    ]
    assert len(vertices._STEP_SETS) == 2
