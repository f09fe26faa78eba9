"""The guards between a solver's answer and a status word: LMI residuals, certificates, status decision.

Tiny systems keep these fast; each test feeds a point or a controller that is wrong in one way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from test_synthesis import integrator_system

from heli_lmi_ros.certify.continuous import (
    ClosedLoop,
    certify,
    closed_loop,
    ellipsoid_invariance,
    hinf_norm,
    step_set_worst_case,
)
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.design.hinf import (
    ACCEPT_FRACTION,
    LMI_MARGIN,
    SynthesisConfig,
    _check_point,
    _Problem,
    synthesize,
    verify_point,
)
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.pipeline import assess, decide_status

CFG = SynthesisConfig(mode="certified", R=np.eye(1), tau1=0.5, invariant_scale=1.0).validated(1)


@pytest.fixture(scope="module")
def good_point():
    """A verified point of the certified SDP on the integrator at tau1 = 0.5."""
    sys = integrator_system()
    status, point = _Problem(sys, CFG).solve(0.5, "CLARABEL")
    assert point is not None, status
    return sys, point


def test_returned_point_passes_every_lmi(good_point):
    sys, point = good_point
    checks = verify_point(sys, CFG, point)
    assert set(checks) == {"X > 0", "bounded-real lemma", "invariance of E(P)", "saturation |u_0| <= 1"}
    assert all(c["passed"] for c in checks.values()), checks
    assert _check_point(sys, CFG, point)[0] == ""


@pytest.mark.parametrize(
    ("broken", "name"),
    [
        (lambda p: {**p, "X": -p["X"]}, "X > 0"),
        (lambda p: {**p, "g2": 0.0}, "bounded-real lemma"),  # D1 = 1: the gain is >= 1 whatever K, L
        (lambda p: {**p, "tau1": 1e3, "tau2": 1e3}, "invariance of E(P)"),  # tau1 X dominates He(A X)
        (lambda p: {**p, "L": 10.0 * p["L"] + 10.0}, "saturation |u_0| <= 1"),
    ],
)
def test_each_violated_lmi_is_named(good_point, broken, name):
    sys, point = good_point
    bad = broken(point)
    checks = verify_point(sys, CFG, bad)
    assert not checks[name]["passed"]
    reason, _ = _check_point(sys, CFG, bad)
    assert name in reason


def test_a_point_meeting_only_the_closure_is_rejected(good_point):
    """gamma^2 lowered until the BRL holds with less than half the margin: rejected, though negative."""
    sys, point = good_point
    lo, hi = 0.0, point["g2"]
    for _ in range(60):  # bisect g2 to where lambda_max(BRL) sits just below 0
        mid = (lo + hi) / 2
        v = verify_point(sys, CFG, {**point, "g2": mid})["bounded-real lemma"]["value"]
        lo, hi = (mid, hi) if v > -0.25 * LMI_MARGIN else (lo, mid)
    v = verify_point(sys, CFG, {**point, "g2": hi})["bounded-real lemma"]
    assert -ACCEPT_FRACTION * LMI_MARGIN < v["value"] < 0.0
    assert not v["passed"]


def test_unstable_closed_loop_is_rejected_by_the_certificates():
    sys = integrator_system()
    K, L = np.array([[0.5, 0.5]]), np.array([[1.0]])  # A_a + B2 K has eigenvalues 0.5 +- 0.87j
    gains = SynthesisResult(status="optimal", reason="", mode="certified", K=K, L=L, gamma=10.0)
    certs = certify(sys, K, L, np.eye(1), np.array([2.0]), gamma=10.0, arbitrary_references=False)
    gains = decide_status(gains, certs)
    assert not certs["checks"]["hurwitz"]["passed"] and gains.status == "uncertified" and not gains.ok
    assert "hurwitz" in gains.reason


def test_gamma_below_the_norm_is_detected():
    sys = integrator_system()
    K, L = np.array([[-1.0, 0.5]]), np.array([[0.5]])
    h, _ = hinf_norm(closed_loop(sys, K, L))
    certs = certify(sys, K, L, np.eye(1), np.array([2.0]), gamma=h * (1 - 1e-6), arbitrary_references=False)
    checks = assess(SynthesisResult("optimal", "", "certified", K=K, L=L, gamma=h * (1 - 1e-6)), certs)
    assert not checks["gamma_upper_bound"]["passed"]
    certs_ok = certify(sys, K, L, np.eye(1), np.array([2.0]), gamma=h * (1 + 1e-6), arbitrary_references=False)
    above = SynthesisResult("optimal", "", "certified", K=K, L=L, gamma=h * (1 + 1e-6))
    assert assess(above, certs_ok)["gamma_upper_bound"]["passed"]


@pytest.mark.parametrize(("R", "invariant"), [(4.0, True), (0.25, False)])
def test_ellipsoid_invariance_of_a_first_order_loop(R, invariant):
    """x' = -x + r, E = {x^2 <= 1}: invariant for |r| <= 1/2 (R = 4), not for |r| <= 2 (R = 1/4)."""
    cl = ClosedLoop(np.array([[-1.0]]), np.array([[1.0]]), np.zeros((1, 1)), np.zeros((1, 1)))
    margin = ellipsoid_invariance(cl, np.eye(1), np.array([[R]]))
    assert (margin < 0.0) is invariant


def two_channel_system() -> tuple[TrackingSystem, np.ndarray, np.ndarray]:
    """A coupled 2-state plant tracking both states, with a stabilising K and L = I."""
    A = np.array([[-1.0, 0.5], [0.0, -2.0]])
    n = p = m = 2
    sys = TrackingSystem(
        A_a=np.block([[A, np.zeros((n, p))], [-np.eye(p), np.zeros((p, p))]]),
        B1=np.vstack([np.zeros((n, p)), np.eye(p)]),
        B2=np.vstack([np.eye(n), np.zeros((p, m))]),
        C=np.hstack([-np.eye(p), np.zeros((p, p))]),
        D1=np.eye(p),
        D2=np.zeros((p, m)),
        C_t=np.eye(p),
        tracked=("x1", "x2"),
        state_names=("x1", "x2", "int_x1", "int_x2"),
        input_names=("u1", "u2"),
    )
    K = np.array([[-3.0, 0.2, 4.0, 0.0], [0.1, -2.0, 0.0, 3.0]])
    return sys, K, np.eye(2)


def _response_matrices(sys, K, L, omega, t):
    """H(t) with u(t) = H(t) c for step target c, by the matrix exponential of the extended system."""
    cl = closed_loop(sys, K, L)
    A_r, B_r, C_r = state_space(omega)
    N, p = cl.A.shape[0], sys.p
    F = np.block([[cl.A, cl.B @ C_r], [np.zeros((2 * p, N)), A_r]])
    G = np.vstack([np.zeros((N, p)), B_r])
    M = np.block([[F, G], [np.zeros((p, F.shape[0] + p))]])
    Cu = np.hstack([K, L @ C_r])
    Phi = expm(M * (t[1] - t[0]))
    E = np.vstack([np.zeros((F.shape[0], p)), np.eye(p)])
    out = []
    for _ in t:
        out.append(Cu @ E[: F.shape[0]])
        E = Phi @ E
    return np.array(out)  # (len(t), m, p)


def test_step_set_with_non_diagonal_R_matches_brute_force():
    sys, K, L = two_channel_system()
    R = np.array([[2.0, 0.9], [0.9, 1.0]])  # tilted ellipse
    omega = np.array([3.0, 1.5])
    wc = step_set_worst_case(sys, K, L, R, omega, dt=1e-3)
    H = _response_matrices(sys, K, L, omega, np.linspace(0.0, 40.0, 8001))
    a = np.linspace(0.0, 2 * math.pi, 721)
    c = np.vstack([np.cos(a), np.sin(a)])
    c /= np.sqrt(np.einsum("ik,ij,jk->k", c, R, c))  # samples of the boundary of E(R)
    brute = np.abs(H @ c).max(axis=(0, 2))
    assert np.all(brute <= wc.bound)
    # The sampled boundary gets within the angular and time resolution of the exact peak, and the
    # bound (inter-sample and tail terms included) is tight to the same resolution.
    assert np.all(brute >= wc.peak * (1 - 1e-4))
    assert np.all(wc.bound <= brute * (1 + 1e-3))
    for i in range(2):
        assert wc.c_worst[i] @ R @ wc.c_worst[i] == pytest.approx(1.0, rel=1e-9)


def test_inter_sample_bound_covers_a_ten_times_finer_grid():
    """On a coarse grid the peak falls between samples; the rigorous bound still covers the fine grid."""
    sys, K, L = two_channel_system()
    R, omega = np.eye(2), np.array([10.0, 10.0])
    coarse = step_set_worst_case(sys, K, L, R, omega, dt=0.02)
    fine = step_set_worst_case(sys, K, L, R, omega, dt=0.002)
    assert coarse.inter_sample == "rigorous"
    assert np.any(coarse.peak < fine.peak)  # the coarse grid alone would understate the peak
    assert np.all(fine.peak <= coarse.bound)


def test_integrator_synthesis_reports_verified_lmis():
    g = synthesize(integrator_system(), SynthesisConfig(mode="certified", R=np.eye(1), tau1=0.5, invariant_scale=1.0))
    assert g.ok and all(c["passed"] for c in g.lmi_checks.values())


def test_failed_resynthesis_keeps_previous_gains_with_a_warning():
    from heli_lmi_ros.runtime.diagnostics import ERROR, OK, WARN, synthesis_status

    failed = SynthesisResult("uncertified", "certificate(s) failed: hurwitz (0.5 vs limit 0)", "certified")
    level, _, message, _ = synthesis_status(failed, None, previous_kept=True)
    assert level == WARN and message == f"re-synthesis failed, previous gains kept: {failed.reason}"
    assert synthesis_status(failed, None)[0] == ERROR  # nothing was ever published
    good = SynthesisResult("certified", "", "certified", gamma=1.2, tau1=0.3, tau2=0.3)
    assert synthesis_status(good, None)[0] == OK


def test_check_point_names_every_failed_lmi_in_one_line(good_point):
    sys, point = good_point
    reason, checks = _check_point(sys, CFG, {**point, "X": -point["X"]})
    failed = [k for k, v in checks.items() if not v["passed"]]
    assert len(failed) >= 2
    assert reason == "LMI residuals fail at the returned point: " + "; ".join(
        f"{k} (worst eigenvalue {checks[k]['value']:.3g}, limit {checks[k]['limit']:.3g})" for k in failed
    )


def test_guards_behind_the_lmis_reject_unstable_and_ill_conditioned_points(good_point, monkeypatch):
    """Defence in depth: with the LMI verification forced to pass, X conditioning and Hurwitz still guard."""
    import heli_lmi_ros.design.hinf as synthesis

    sys, point = good_point
    monkeypatch.setattr(synthesis, "verify_point", lambda *a: {"X > 0": {"passed": True, "value": 1.0, "limit": 0}})
    X = np.diag([1.0, 1.0])
    unstable = {**point, "X": X, "W": np.array([[0.5, 0.5]])}  # K = W X^-1 = [0.5, 0.5]: eigenvalues 0.5 +- 0.87j
    assert "not Hurwitz (max real part 0.5)" in synthesis._check_point(sys, CFG, unstable)[0]
    ill = {**point, "X": np.diag([1.0, 1e-13]), "W": np.array([[-1.0, 0.0]])}
    assert "ill-conditioned (cond 1e+13 > 1e+12)" in synthesis._check_point(sys, CFG, ill)[0]
    fine = {**point, "X": np.diag([1.0, 1e-11]), "W": np.array([[-1.0, 1e-11]])}
    assert synthesis._check_point(sys, CFG, fine)[0] == ""


def test_paper_mode_point_is_verified_with_eq_11():
    sys = integrator_system()
    cfg = SynthesisConfig(mode="paper", R=np.eye(1), tau1=0.5).validated(1)
    status, point = _Problem(sys, cfg).solve(0.5, "CLARABEL")
    assert point is not None, status
    checks = verify_point(sys, cfg, point)
    assert set(checks) == {"X > 0", "eq. 23", "eq. 24", "tau2 < tau1 (eq. 11)"}
    assert all(c["passed"] for c in checks.values())
    assert checks["tau2 < tau1 (eq. 11)"]["value"] == pytest.approx(0.5 - point["tau2"], abs=1e-12)
    assert not verify_point(sys, cfg, {**point, "tau2": 0.6})["tau2 < tau1 (eq. 11)"]["passed"]


def test_ellipsoid_invariance_value_is_the_minimum_over_the_multiplier():
    """Against a dense grid of alpha, on a slow loop whose best multiplier is well below 1."""
    A = np.array([[-0.05, 0.02], [0.0, -0.08]])
    B = np.array([[0.3], [0.1]])
    cl = ClosedLoop(A, B, np.zeros((1, 2)), np.zeros((1, 1)))
    P, R = np.array([[7.0, 1.0], [1.0, 3.0]]), np.array([[900.0]])
    scale = np.linalg.norm(P, 2)
    alphas = np.logspace(-4, 3, 20001)
    lam = np.array(
        [
            np.linalg.eigvalsh(np.block([[A.T @ P + P @ A + a * P, P @ B], [B.T @ P, -a * R]]) / scale).max()
            for a in alphas
        ]
    )
    k = int(np.argmin(lam))
    assert 1e-3 < alphas[k] < 1.0 and lam[k] < 0.0  # an interior optimum below 1, and invariant
    value = ellipsoid_invariance(cl, P, R)
    # value = min + an eigvalsh error bound of about 1e-15; the grid brackets the minimum to 1e-9.
    assert lam[k] - 1e-9 <= value <= lam[k] + 1e-12


def test_robust_status_reports_every_vertex_check_with_its_worst_vertex():
    from heli_lmi_ros.runtime.diagnostics import synthesis_status

    checks = {
        "hurwitz": {"passed": True, "value": -0.9, "limit": 0.0, "vertex": "m@force=0.8"},
        "step_set_saturation_free": {"passed": False, "value": 1.3, "limit": 1.0, "vertex": "m@force=1.2"},
    }
    certificates = {
        "hinf_norm": 2.0,
        "step_set_bound": [0.5, 0.1, 0.1, 0.1],
        "checks": {},
        "vertex_certificates": {"vertices": [{}, {}], "checks": checks},
    }
    gains = SynthesisResult("certified", "", "certified", gamma=2.0)
    _, _, _, values = synthesis_status(gains, certificates)
    assert values["vertices"] == 2
    assert values["vertex_hurwitz"] == "True (-0.9 vs 0 at m@force=0.8)"
    assert values["vertex_step_set_saturation_free"] == "False (1.3 vs 1 at m@force=1.2)"
