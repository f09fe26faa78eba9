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

from heli_lmi_ros.actuators import IDEAL_PARAMS
from heli_lmi_ros.design import build_design
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.reference import state_space
from heli_lmi_ros.robust_certify import _decay_rate, augmented, certify_vertices, common_lyapunov, vertex_system
from heli_lmi_ros.settings import validate
from heli_lmi_ros.tracking import TrackingSystem, augment
from heli_lmi_ros.uncertainty import from_params

pytestmark = pytest.mark.slow

K = np.array([[0.0, 1.0]])
L = np.zeros((1, 1))
OMEGA = np.array([2.0])
#: Vertices (a, b): closed-loop eigenvalues -0.25 +- 0.97j and -0.5 +- 1.32j, with a common Lyapunov matrix.
PAIR = ((-0.5, 1.0), (-1.0, 2.0))


def _system(a: float, b: float) -> TrackingSystem:
    """Build the one-state tracking system of eq. 2-3 (W_e = W_i = 1, no control weight)."""
    return TrackingSystem(
        A_a=np.array([[a, 0.0], [-1.0, 0.0]]),
        B1=np.array([[0.0], [1.0]]),
        B2=np.array([[b], [0.0]]),
        C=np.array([[-1.0, 0.0], [0.0, 1.0]]),
        D1=np.array([[1.0], [0.0]]),
        D2=np.zeros((2, 1)),
        C_t=np.array([[1.0]]),
        tracked=("x",),
        state_names=("x", "int_x"),
        input_names=("u",),
    )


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
    ref = min(-scipy.linalg.eigh(A_v.T @ P + P @ A_v, P, eigvals_only=True).max() / 2.0 for A_v in A)
    assert _decay_rate(P, A) == pytest.approx(ref, rel=1e-10)
    skew = np.triu(M, 1) - np.triu(M, 1).T
    assert _decay_rate(P + skew, A) == pytest.approx(ref, rel=1e-10)  # only the symmetric part counts
    assert _decay_rate(-P, A) is None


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
    assert qs == {
        "holds": False,
        "reason": "no re-checked common P (solver_error)",
        "decay_rate": None,
        "decay_rate_upper": 1.0,
        "cond_P": None,
        "solver_status": "solver_error",
    }


def test_a_rate_below_the_margin_does_not_count():
    # the scalar A = -eps has decay rate exactly eps for every P > 0
    assert common_lyapunov([np.array([[-1e-10]])], iterations=0)["holds"] is False
    assert common_lyapunov([np.array([[-1e-3]])], iterations=0)["decay_rate"] == pytest.approx(1e-3, rel=1e-9)
