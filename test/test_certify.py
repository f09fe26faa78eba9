"""Certificates against analytic values and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from models import scalar_tracking_system
from scipy.linalg import expm, solve_continuous_lyapunov, sqrtm

from heli_lmi_ros.certify.continuous import (
    ClosedLoop,
    _interval_growth,
    certify,
    closed_loop,
    ellipsoid_invariance,
    failed_checks,
    frequency_response,
    hinf_norm,
    invariant_set_guarantee,
    product_set_bound,
    sigma_max,
    step_set_worst_case,
    sweep_norm,
)
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.reference import state_space


@pytest.mark.parametrize("zeta", [0.05, 0.2, 0.5])
def test_hinf_of_a_second_order_resonance(zeta):
    w0 = 3.0
    cl = ClosedLoop(
        A=np.array([[0.0, 1.0], [-w0 * w0, -2 * zeta * w0]]),
        B=np.array([[0.0], [w0 * w0]]),
        C=np.array([[1.0, 0.0]]),
        D=np.zeros((1, 1)),
    )
    exact = 1.0 / (2 * zeta * math.sqrt(1 - zeta * zeta))
    norm, w = hinf_norm(cl)
    assert norm == pytest.approx(exact, rel=1e-7)
    assert w == pytest.approx(w0 * math.sqrt(1 - 2 * zeta * zeta), rel=1e-3)


def test_hinf_is_never_below_a_dense_sweep(rng):
    for _ in range(5):
        n, m, p = 6, 2, 3
        A = rng.normal(size=(n, n))
        A -= (np.linalg.eigvals(A).real.max() + 0.3) * np.eye(n)
        cl = ClosedLoop(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m)))
        h, _ = hinf_norm(cl)
        s, _ = sweep_norm(cl, points=20000)
        # The sweep is a lower bound; BBBS is exact to 2e-8, so the sweep may not exceed it.
        assert s <= h * (1 + 1e-7)
        assert s >= h * (1 - 1e-3)


def test_unstable_loop_has_infinite_norm():
    cl = ClosedLoop(np.array([[0.1]]), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)))
    assert hinf_norm(cl)[0] == math.inf


def _continuous_u(design, gains, c, t):
    """u(t) for step target c, by the matrix exponential of the extended system (no time stepping)."""
    sys = design.system
    cl = closed_loop(sys, gains.K, gains.L)
    A_r, B_r, C_r = state_space(design.omega)
    N, p = cl.A.shape[0], sys.p
    F = np.block([[cl.A, cl.B @ C_r], [np.zeros((2 * p, N)), A_r]])
    G = np.vstack([np.zeros((N, p)), B_r])
    M = np.block([[F, G @ c[:, None]], [np.zeros((1, F.shape[0] + 1))]])
    Cu = np.hstack([gains.K, gains.L @ C_r, np.zeros((gains.K.shape[0], 1))])
    e0 = np.zeros(F.shape[0] + 1)
    e0[-1] = 1.0
    return np.array([Cu @ expm(M * tk) @ e0 for tk in t])


def test_step_set_worst_case_matches_brute_force(paper_tau1, rng):
    design, gains, _ = paper_tau1
    wc = step_set_worst_case(design.system, gains.K, gains.L, design.R, design.omega)
    for i in range(gains.K.shape[0]):
        c = wc.c_worst[i]
        assert c @ design.R @ c == pytest.approx(1.0, rel=1e-9)  # on the boundary of E(R)
        t = wc.t_peak[i] + np.linspace(-0.002, 0.002, 9)
        u = _continuous_u(design, gains, c, t[t > 0])
        # The extreme step reaches the grid peak (an independent computation) and stays under the bound
        # between samples too (these samples are twice as fine as the certificate's grid).
        dense = np.abs(u[:, i]).max()
        assert wc.peak[i] * (1 - 1e-9) <= dense <= wc.bound[i]
    # Random steps inside E(R) never exceed the bound, sampled densely over the whole response.
    t = np.linspace(0.0, 40.0, 801)
    for _ in range(5):
        c = rng.normal(size=4)
        c /= math.sqrt(c @ design.R @ c)
        u = _continuous_u(design, gains, c, t)
        assert np.all(np.abs(u).max(axis=0) <= wc.bound + 1e-12)
    assert np.all(wc.bound >= wc.peak)


def test_product_set_bound_is_attained(paper_tau1, rng):
    _, gains, _ = paper_tau1
    P, R = gains.P, np.diag([0.01, 0.0625, 0.0625, 1.6211])
    b = product_set_bound(gains.K, gains.L, P, R)
    Pih, Rih = np.linalg.inv(np.linalg.cholesky(P)).T, np.linalg.inv(np.linalg.cholesky(R)).T
    for i in range(4):
        # Maximisers: x = P^-1 k^T / ||.||_P, r = R^-1 l^T / ||.||_R.
        x = Pih @ (Pih.T @ gains.K[i])
        x /= math.sqrt(x @ P @ x)
        r = Rih @ (Rih.T @ gains.L[i])
        r /= math.sqrt(r @ R @ r)
        assert gains.K[i] @ x + gains.L[i] @ r == pytest.approx(b[i], rel=1e-9)
        for _ in range(100):  # and nothing inside the product set beats it
            xs, rs = rng.normal(size=15), rng.normal(size=4)
            xs /= math.sqrt(xs @ P @ xs)
            rs /= math.sqrt(rs @ R @ rs)
            assert abs(gains.K[i] @ xs + gains.L[i] @ rs) <= b[i] * (1 + 1e-12)


def _stable(rng, n: int, shift: float = 0.3) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A - (np.linalg.eigvals(A).real.max() + shift) * np.eye(n)


def _solve_response(A, B, C, z):
    """Reference ``C (z I - A)^-1 B`` by a dense solve at each point."""
    return np.array([C @ np.linalg.solve(zk * np.eye(A.shape[0]) - A, B) for zk in z])


def test_closed_loop_is_eq_5(rng):
    n, p, m = 4, 2, 3
    sys = TrackingSystem(
        A_a=rng.normal(size=(n + p, n + p)),
        B1=rng.normal(size=(n + p, p)),
        B2=rng.normal(size=(n + p, m)),
        C=rng.normal(size=(5, n + p)),
        D1=rng.normal(size=(5, p)),
        D2=rng.normal(size=(5, m)),
        C_t=np.eye(p, n),
        tracked=("a", "b"),
        state_names=tuple("abcdef"),
        input_names=("x", "y", "z"),
    )
    K, L = rng.normal(size=(m, n + p)), rng.normal(size=(m, p))
    cl = closed_loop(sys, K, L)
    for got, ref in ((cl.A, sys.A_a + sys.B2 @ K), (cl.B, sys.B1 + sys.B2 @ L)):
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)
    for got, ref in ((cl.C, sys.C + sys.D2 @ K), (cl.D, sys.D1 + sys.D2 @ L)):
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)


def test_frequency_response_equals_a_dense_solve_also_on_a_jordan_block(rng):
    n = 6
    A = _stable(rng, n)
    A[3:, 3:] = np.diag([1.0, 1.0], -1)  # a delay line's nilpotent shift
    A[3:, :3] = 0.0
    B, C = rng.normal(size=(n, 2)), rng.normal(size=(3, n))
    z = np.concatenate([1j * np.array([0.05, 0.3, 7.0]), np.exp(1j * np.array([0.1, 2.0]))])  # not at A's 0
    G = frequency_response(A, B, C, z)
    assert G.shape == (5, 3, 2)
    np.testing.assert_allclose(G, _solve_response(A, B, C, z), rtol=1e-10, atol=1e-12)
    cl = ClosedLoop(A, B, C, rng.normal(size=(3, 2)))
    ref = [np.linalg.svd(g + cl.D, compute_uv=False)[0] for g in _solve_response(A, B, C, 1j * np.array([0.5, 4.0]))]
    np.testing.assert_allclose(sigma_max(cl, [0.5, 4.0]), ref, rtol=1e-10)
    np.testing.assert_allclose(sigma_max(cl, 4.0), ref[1:], rtol=1e-10)  # a scalar frequency too


@pytest.mark.parametrize("seed", range(6))
def test_hinf_equals_python_control_and_names_its_peak(seed):
    control = pytest.importorskip("control")
    rng = np.random.default_rng(seed)
    n, m, p = 5, 2, 3
    A = _stable(rng, n, 0.05 + 0.1 * seed)
    cl = ClosedLoop(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m)) * (seed % 2))
    ref = float(control.linfnorm(control.ss(cl.A, cl.B, cl.C, cl.D))[0])
    h, w = hinf_norm(cl)
    # a sigma_max value (a lower bound) within the iteration's 2 rtol of the norm
    assert ref * (1 - 3e-8) <= h <= ref * (1 + 1e-9)
    assert float(sigma_max(cl, w)[0]) == pytest.approx(h, rel=1e-12)
    loose, _ = hinf_norm(cl, rtol=1e-3)
    assert ref * (1 - 2.5e-3) <= loose <= ref * (1 + 1e-9)


def test_hinf_of_two_resonances_finds_the_higher_one():
    # 1/(s^2 + 0.02 s + 1) peaks at 50 near 1 rad/s; 2/(s^2 + 2 s + 100) at 0.1 near 10 rad/s
    A = np.zeros((4, 4))
    A[:2, :2] = [[0.0, 1.0], [-1.0, -0.02]]
    A[2:, 2:] = [[0.0, 1.0], [-100.0, -2.0]]
    B = np.array([[0.0], [1.0], [0.0], [2.0]])
    C = np.array([[1.0, 0.0, 1.0, 0.0]])
    cl = ClosedLoop(A, B, C, np.zeros((1, 1)))
    h, w = hinf_norm(cl)
    w_dense = np.linspace(0.9, 1.1, 200_001)
    brute = sigma_max(cl, w_dense)
    assert brute.max() <= h * (1 + 1e-12) and h <= brute.max() * (1 + 1e-7)
    assert w == pytest.approx(w_dense[np.argmax(brute)], abs=1e-5)


def test_a_static_gain_has_its_norm_at_every_frequency():
    # G(s) = 2 - 1/(s + 1): |G| rises from 1 at w = 0 to 2 at infinity, where no candidate lies
    cl = ClosedLoop(np.array([[-1.0]]), np.array([[1.0]]), np.array([[-1.0]]), np.array([[2.0]]))
    h, _ = hinf_norm(cl)
    assert h == 2.0
    assert hinf_norm(ClosedLoop(np.array([[0.0]]), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))))[0] == math.inf


def test_a_feedthrough_norm_is_its_spectral_norm():
    # G(s) = I + 0.01 / (s + 1) I: the norm is 1.01 at w = 0, below ||D||_F = sqrt 2
    cl = ClosedLoop(-np.eye(2), 0.1 * np.eye(2), 0.1 * np.eye(2), np.eye(2))
    assert hinf_norm(cl)[0] == pytest.approx(1.01, rel=1e-8)


def test_sweep_norm_is_the_peak_of_its_log_grid():
    A = np.array([[0.0, 1.0], [-9.0, -0.3]])
    cl = ClosedLoop(A, np.array([[0.0], [9.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    for args, grid in (((), np.logspace(-4.0, 4.0, 4000)), ((0.1, 10.0, 77), np.logspace(-1.0, 1.0, 77))):
        w = np.concatenate([[0.0], grid])
        s = np.abs(_solve_response(A, cl.B, cl.C, 1j * w)[:, 0, 0])
        got, w_got = sweep_norm(cl, *args)
        assert got == pytest.approx(s.max(), rel=1e-12) and w_got == w[np.argmax(s)]
    static = ClosedLoop(-np.eye(1), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)))
    assert sweep_norm(static) == (1.0, 0.0)  # 1/(s + 1): the peak is the grid's w = 0


def test_interval_growth_bounds_a_dense_sup_tightly(rng):
    F = _stable(rng, 4) * 3.0
    CuF = rng.normal(size=(2, 4))
    dt = 0.05
    sup = _interval_growth(CuF, F, dt)
    s = np.linspace(0.0, dt, 4001)
    rows = np.array([np.linalg.norm(CuF @ (expm(F * sk) - np.eye(4)), axis=1) for sk in s])
    brute = rows.max(axis=0)
    reach = np.array([np.linalg.norm(CuF @ expm(F * sk), axis=1) for sk in s]).max(axis=0)
    # the bound adds at most ||row|| (e^{||F|| delta} - 1) <= ||row|| * 0.01 * e^0.01 to the sup
    assert np.all(brute <= sup) and np.all(sup <= brute + reach * 0.0102)
    fine = _interval_growth(CuF, F, dt, step_norm=1e-4)
    assert np.all(brute <= fine) and np.all(fine <= brute + reach * 1.1e-4)
    one = _interval_growth(CuF, F * 1e-6, dt)  # ||F|| dt below step_norm: one sub-interval
    assert np.all(one >= np.linalg.norm(CuF @ (expm(F * 1e-6 * dt) - np.eye(4)), axis=1))


def test_product_set_bound_is_the_closed_form(rng):
    m, n, p = 3, 5, 2
    K, L = rng.normal(size=(m, n)), rng.normal(size=(m, p))
    M, N = rng.normal(size=(n, n)), rng.normal(size=(p, p))
    P, R = M @ M.T + 0.1 * np.eye(n), N @ N.T + 0.1 * np.eye(p)
    ref = [math.sqrt(K[i] @ np.linalg.solve(P, K[i])) + math.sqrt(L[i] @ np.linalg.solve(R, L[i])) for i in range(m)]
    np.testing.assert_allclose(product_set_bound(K, L, P, R), ref, rtol=1e-12)


def test_failed_checks_name_value_limit_and_vertex():
    checks = {
        "a": {"passed": True, "value": 1.0, "limit": 2.0},
        "b": {"passed": False, "value": 1.23456789, "limit": 1.0},
        "c": {"passed": False, "value": -0.5, "limit": 0.0, "vertex": "m@g=1.2"},
    }
    assert failed_checks(checks) == ["b (1.23457 vs limit 1)", "c (-0.5 vs limit 0 at m@g=1.2)"]


def _first_order(a: float, b: float, k: float, l: float) -> tuple[TrackingSystem, np.ndarray, np.ndarray]:
    """``x' = -a x + b u``, ``xi' = r - x``; gains on x only, so ``x' = -a x + b k x + b l r``."""
    # a leaky integral keeps the loop Hurwitz with K on x only
    sys = scalar_tracking_system(np.array([[-a, 0.0], [-1.0, -1.0]]), b)
    return sys, np.array([[k, 0.0]]), np.array([[l]])


def test_the_invariant_set_of_a_first_order_loop_is_its_exact_interval():
    # x' = -x + r, |r| <= 1/sqrt(R): the smallest invariant interval is |x| <= 1/sqrt(R), so with u = k x + l r
    # the S-procedure (lossless with one constraint) bounds |u| by (|k| + |l|) / sqrt(R) at alpha = 1
    a, R = 1.0, np.array([[4.0]])
    cl = ClosedLoop(np.array([[-a]]), np.array([[1.0]]), np.eye(1), np.zeros((1, 1)))
    K, L = np.array([[0.6]]), np.array([[0.5]])
    out = invariant_set_guarantee(cl, K, L, R)
    exact = (0.6 + 0.5) / 2.0
    # the multiplier search's xatol 0.05 on log alpha loses at most a^2 / (alpha (2 a - alpha)) - 1 = 0.3 %
    assert exact * (1 - 1e-6) <= out["bound"][0] <= exact * 1.0026**0.5 * (1 + 1e-4)
    assert out["holds"] and out["reason"] == "" and out["reference_scale"] == pytest.approx(1.0 / out["bound"][0])
    assert out["alpha"] == pytest.approx(a, rel=0.06)
    big = invariant_set_guarantee(cl, K * 4.0, L * 4.0, R)
    assert not big["holds"] and big["reference_scale"] == pytest.approx(1.0 / big["bound"][0])
    assert big["bound"][0] == pytest.approx(4.0 * out["bound"][0], rel=1e-3)  # linear in the gains
    unstable = ClosedLoop(np.array([[0.5]]), np.array([[1.0]]), np.eye(1), np.zeros((1, 1)))
    assert invariant_set_guarantee(unstable, K, L, R) == {
        "holds": False,
        "reason": "no invariant ellipsoid found",
        "bound": None,
        "reference_scale": 0.0,
    }


def test_certify_collects_every_certificate(rng):
    control = pytest.importorskip("control")
    sys, K, L = _first_order(1.0, 2.0, -1.0, 0.5)
    R, omega = np.array([[4.0]]), np.array([2.0])
    cl = closed_loop(sys, K, L)
    P = solve_continuous_lyapunov(cl.A.T, -np.eye(2))
    out = certify(sys, K, L, R, omega, gamma=None, P=P, arbitrary_references=False)
    ev = np.linalg.eigvals(cl.A)
    ref_norm = float(control.linfnorm(control.ss(cl.A, cl.B, cl.C, cl.D))[0])
    assert out["hurwitz"] and out["max_real_eig"] == ev.real.max() and out["decay_rate"] == -ev.real.max()
    assert out["eigenvalues"] == sorted([[e.real, e.imag] for e in ev])
    assert out["hinf_norm"] == pytest.approx(ref_norm, rel=3e-8) and out["gamma_is_upper_bound"] is None
    assert out["hinf_sweep"] <= out["hinf_norm"] * (1 + 1e-12) and out["hinf_sweep"] == pytest.approx(
        ref_norm, rel=1e-3
    )
    # T_rz -> D = [1; 0] at infinite frequency: here ||D|| is the norm, and its omega the best finite candidate
    assert (out["hinf_norm"], out["hinf_omega"]) == hinf_norm(cl, 1e-8) and out["hinf_norm"] == 1.0
    assert (out["hinf_sweep"], out["hinf_sweep_omega"]) == sweep_norm(cl)
    wc = step_set_worst_case(sys, K, L, R, omega)
    assert out["step_set_bound"] == wc.bound.tolist() and out["step_set_peak"] == wc.peak.tolist()
    assert out["step_set_t_peak"] == wc.t_peak.tolist() and out["step_set_worst_target"] == wc.c_worst.tolist()
    assert out["step_set_horizon_s"] == wc.horizon and out["step_set_inter_sample"] == "rigorous"
    assert out["step_set_saturation_free"] is bool(wc.bound.max() <= 1.0)
    # E(P): the closed forms of product_set_bound and the spectral-norm bound (scipy's sqrtm)
    Pm12, Rm12 = np.linalg.inv(sqrtm(P)).real, np.linalg.inv(sqrtm(R)).real
    assert out["ellipsoid_bound"] == pytest.approx(
        [math.sqrt(K[0] @ np.linalg.solve(P, K[0])) + math.sqrt(L[0] @ np.linalg.solve(R, L[0]))], rel=1e-12
    )
    assert out["ellipsoid_norm_bound"] == pytest.approx(
        np.linalg.norm(K @ Pm12, 2) + np.linalg.norm(L @ Rm12, 2), rel=1e-10
    )
    assert out["ellipsoid_invariance_margin"] == ellipsoid_invariance(cl, P, R)
    assert out["ellipsoid_invariant"] is (out["ellipsoid_invariance_margin"] < 0.0)
    assert "arbitrary_reference" not in out
    # gamma at the norm's tolerance; another reference set for E(P)
    h = out["hinf_norm"]
    # the norm is accurate to 2 rtol = 2e-8: gamma must exceed it by that factor
    assert certify(sys, K, L, R, omega, gamma=h * (1 + 2.5e-8), arbitrary_references=False)["gamma_is_upper_bound"]
    assert not certify(sys, K, L, R, omega, gamma=h * (1 + 1.5e-8), arbitrary_references=False)["gamma_is_upper_bound"]
    exact = h * (1.0 + 2.0 * 1e-8)  # on the limit itself: an upper bound
    assert certify(sys, K, L, R, omega, gamma=exact, arbitrary_references=False)["gamma_is_upper_bound"]
    R2 = np.array([[9.0]])
    other = certify(sys, K, L, R, omega, P=P, R_invariant=R2, arbitrary_references=False)
    assert other["ellipsoid_bound"] == pytest.approx(product_set_bound(K, L, P, R2).tolist(), rel=1e-14)
    assert other["ellipsoid_invariance_margin"] == ellipsoid_invariance(cl, P, R2)
    assert other["step_set_bound"] == out["step_set_bound"]  # the step set keeps R
    full = certify(sys, K, L, R, omega)
    assert full["arbitrary_reference"] == invariant_set_guarantee(cl, K, L, R)
    assert "ellipsoid_bound" not in full


def test_certify_of_an_unstable_loop_reports_infinite_bounds():
    sys, K, L = _first_order(-0.5, 1.0, 0.0, 0.0)  # x' = 0.5 x
    out = certify(sys, K, L, np.array([[1.0]]), np.array([2.0]), gamma=10.0, arbitrary_references=False)
    assert not out["hurwitz"] and out["max_real_eig"] == 0.5 and out["decay_rate"] == -0.5
    assert out["hinf_norm"] == math.inf and math.isnan(out["hinf_omega"])
    assert out["hinf_sweep"] == math.inf and math.isnan(out["hinf_sweep_omega"])
    assert out["gamma_is_upper_bound"] is False
    assert out["step_set_bound"] == [math.inf] and out["step_set_peak"] == [math.inf]
    assert all(math.isnan(v) for v in out["step_set_t_peak"]) and all(
        math.isnan(v) for v in out["step_set_worst_target"][0]
    )
    assert np.array(out["step_set_worst_target"]).shape == (1, 1)
    assert out["step_set_horizon_s"] == 0.0 and out["step_set_inter_sample"] == "none: unstable loop"
    assert out["step_set_saturation_free"] is False


def test_certify_of_a_marginal_loop_reports_infinite_bounds():
    # no feedback on x' = 0: the plant's eigenvalue is exactly 0 (a triangular closed loop), not Hurwitz
    sys, K, L = _first_order(0.0, 1.0, 0.0, 0.0)
    out = certify(sys, K, L, np.array([[1.0]]), np.array([2.0]), arbitrary_references=False)
    assert out["max_real_eig"] == 0.0 and not out["hurwitz"]
    assert out["hinf_norm"] == math.inf and out["step_set_bound"] == [math.inf]
    assert out["step_set_inter_sample"] == "none: unstable loop"


def test_certify_on_two_inputs_bounds_the_step_set_and_the_ellipsoid():
    # x' = A x + u tracking both states; E(P) from a Lyapunov equation; the spectral norms by scipy's sqrtm
    A = np.array([[-1.0, 0.5], [0.0, -2.0]])
    sys = TrackingSystem(
        A_a=np.block([[A, np.zeros((2, 2))], [-np.eye(2), np.zeros((2, 2))]]),
        B1=np.vstack([np.zeros((2, 2)), np.eye(2)]),
        B2=np.vstack([np.eye(2), np.zeros((2, 2))]),
        C=np.hstack([-np.eye(2), np.zeros((2, 2))]),
        D1=np.eye(2),
        D2=np.zeros((2, 2)),
        C_t=np.eye(2),
        tracked=("x1", "x2"),
        state_names=("x1", "x2", "int_x1", "int_x2"),
        input_names=("u1", "u2"),
    )
    K = np.array([[-3.0, 0.2, 4.0, 0.0], [0.1, -2.0, 0.0, 3.0]])
    L, omega = np.array([[1.0, 0.5], [0.0, 1.0]]), np.array([3.0, 1.5])
    R = np.array([[2.0, 0.3], [0.3, 1.0]])
    cl = closed_loop(sys, K, L)
    P = solve_continuous_lyapunov(cl.A.T, -np.eye(4))
    out = certify(sys, K, L, R, omega, P=P, arbitrary_references=False)
    ref = np.linalg.norm(K @ np.linalg.inv(sqrtm(P)).real, 2) + np.linalg.norm(L @ np.linalg.inv(sqrtm(R)).real, 2)
    assert out["ellipsoid_norm_bound"] == pytest.approx(ref, rel=1e-10)
    # a step set 1.5 times too large: saturation is no longer excluded (the bound is linear in the step size)
    worst = max(out["step_set_bound"])
    big = certify(sys, K, L, R * (worst / 1.5) ** 2, omega, arbitrary_references=False)
    assert max(big["step_set_bound"]) == pytest.approx(1.5, rel=1e-6) and not big["step_set_saturation_free"]
    small = certify(sys, K, L, R * (worst / 0.9) ** 2, omega, arbitrary_references=False)
    assert small["step_set_saturation_free"]
    # references 30 times larger than E(P) admits: the ellipsoid is not invariant
    loose = certify(sys, K, L, R, omega, P=P, R_invariant=R / 900.0, arbitrary_references=False)
    assert loose["ellipsoid_invariance_margin"] > 0.0 and not loose["ellipsoid_invariant"]
