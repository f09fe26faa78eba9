"""Certificates against analytic values and brute force."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from models import scalar_tracking_system
from scipy.linalg import cholesky, expm, solve_continuous_lyapunov, sqrtm
from scipy.optimize import OptimizeWarning

from heli_lmi_ros.certify.continuous import (
    INVARIANCE_MARGIN,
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


def _second_order(w0: float, zeta: float) -> ClosedLoop:
    """``w0^2 / (s^2 + 2 zeta w0 s + w0^2)``."""
    return ClosedLoop(
        A=np.array([[0.0, 1.0], [-w0 * w0, -2 * zeta * w0]]),
        B=np.array([[0.0], [w0 * w0]]),
        C=np.array([[1.0, 0.0]]),
        D=np.zeros((1, 1)),
    )


def test_hinf_of_a_well_damped_pair_is_its_dc_gain():
    # zeta >= 1/sqrt 2: |G(jw)|^2 = 1 / ((1 - w^2)^2 + (2 zeta w)^2) <= 1, the peak at w = 0, between no poles
    norm, w = hinf_norm(_second_order(1.0, 0.9))
    assert norm == pytest.approx(1.0, rel=1e-12) and w == 0.0


@pytest.mark.parametrize("w0", [1e-3, 1e3])
def test_hinf_of_a_resonance_far_from_1_rad_s(w0):
    # the imaginary-axis test is relative to |eigenvalue|: the same resonance at 1e3 and 1e-3 rad/s
    zeta = 0.3
    norm, w = hinf_norm(_second_order(w0, zeta))
    assert norm == pytest.approx(1.0 / (2 * zeta * math.sqrt(1 - zeta * zeta)), rel=1e-7)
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
    loose, w_loose = hinf_norm(cl, rtol=1e-3)
    assert ref * (1 - 2.5e-3) <= loose <= ref * (1 + 1e-9)
    assert float(sigma_max(cl, w_loose)[0]) == pytest.approx(loose, rel=1e-12)  # where it was found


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
    for scale in (2.5, 4.0):  # bounds of 1.4 and 2.2: no guarantee
        big = invariant_set_guarantee(cl, K * scale, L * scale, R)
        assert not big["holds"] and big["reference_scale"] == pytest.approx(1.0 / big["bound"][0])
        assert big["bound"][0] == pytest.approx(scale * out["bound"][0], rel=1e-3)  # linear in the gains
    unstable = ClosedLoop(np.array([[0.5]]), np.array([[1.0]]), np.eye(1), np.zeros((1, 1)))
    assert invariant_set_guarantee(unstable, K, L, R) == {
        "holds": False,
        "reason": "no invariant ellipsoid found",
        "bound": None,
        "reference_scale": 0.0,
    }


def _scalar_invariant_bound(a: float, b: float, R: float, k: float, l: float, alpha: float) -> float:
    """Closed form of the analysis SDP at multiplier alpha on ``x' = -a x + b r``, with its strictness margin.

    ``[[(alpha - 2a) Q, b], [b, -alpha R]] <= -eps I`` holds iff both diagonal entries are <= -eps and
    ``((2a - alpha) Q - eps) (alpha R - eps) >= b^2``: the least Q is ``(b^2 / (alpha R - eps) + eps) / (2a - alpha)``
    (above the constraint ``Q >= eps``), and the bound is ``|k| sqrt(Q) + |l| / sqrt(R)``.
    """
    eps = INVARIANCE_MARGIN
    Q = (b * b / (alpha * R - eps) + eps) / (2.0 * a - alpha)
    return abs(k) * math.sqrt(Q) + abs(l) / math.sqrt(R)


@pytest.mark.slow
@pytest.mark.parametrize(("a", "b", "R", "k", "l"), [(1.0, 1.0, 4.0, 0.6, 0.5), (2.0, 0.5, 9.0, -1.5, 0.3)])
def test_the_analysis_sdp_of_a_scalar_loop_is_its_closed_form_at_the_multiplier_found(a, b, R, k, l):
    # Clarabel's relative gap tolerance 1e-8 on mu = k^2 Q: 1e-7 on the bound leaves a factor 5, and the
    # margin eps = 1e-6 moves the bound by 6e-7 (first loop) and 1e-5 (second) relative
    cl = ClosedLoop(np.array([[-a]]), np.array([[b]]), np.eye(1), np.zeros((1, 1)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", OptimizeWarning)  # the multiplier search's options are all scipy's
        out = invariant_set_guarantee(cl, np.array([[k]]), np.array([[l]]), np.array([[R]]))
    assert out["bound"][0] == pytest.approx(_scalar_invariant_bound(a, b, R, k, l, out["alpha"]), rel=1e-7)
    # the bound is convex in alpha with its minimum at alpha = a (the exact interval |x| <= b / (a sqrt R))
    exact = abs(k) * b / (a * math.sqrt(R)) + abs(l) / math.sqrt(R)
    assert exact * (1 - 1e-6) <= out["bound"][0] <= exact * 1.0026**0.5 * (1 + 1e-4)


def _analysis_mu(A, B, R, K, alpha):
    """Solve ``min max_i k_i Q k_i^T`` s.t. ``[[He(A Q) + alpha Q, B], [B^T, -alpha R]] <= 0``, Q >= 0 by SCS.

    inf if infeasible.
    """
    import cvxpy as cp

    Q, mu = cp.Variable((A.shape[0],) * 2, symmetric=True), cp.Variable()
    M = cp.bmat([[A @ Q + Q @ A.T + alpha * Q, B], [B.T, -alpha * R]])
    prob = cp.Problem(cp.Minimize(mu), [M << 0, Q >> 0] + [K[i] @ Q @ K[i] <= mu for i in range(K.shape[0])])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="SCS", eps_abs=1e-9, eps_rel=1e-9, max_iters=100_000)
    return math.inf if mu.value is None else float(mu.value)


@pytest.mark.slow
def test_the_analysis_sdp_constrains_every_input_and_searches_the_multiplier():
    """Two states, two references, three inputs (more than states): the third input binds.

    Referee: the same analysis problem without the strictness margin, solved by SCS, at the multiplier
    found and on a grid of multipliers up to the decay limit (alpha < 2 * 2: A's eigenvalues are -2 +- j).
    """
    A = np.array([[-1.0, 2.0], [-1.0, -3.0]])
    B = np.array([[1.0, 0.0], [0.5, 1.0]])
    R = np.array([[3.0, 0.5], [0.5, 2.0]])
    K = np.array([[1.0, 0.2], [0.3, -0.5], [-1.2, 1.5]])
    L = np.array([[0.2, 0.1], [0.0, 0.3], [0.4, -0.2]])
    out = invariant_set_guarantee(ClosedLoop(A, B, np.eye(2), np.zeros((2, 2))), K, L, R)
    lr = np.array([math.sqrt(v @ np.linalg.solve(R, v)) for v in L])  # ||l_i R^-1/2||
    kq = (np.array(out["bound"]) - lr) ** 2  # k_i Q k_i^T at the returned ellipsoid
    assert int(np.argmax(kq)) == 2
    # at the multiplier found: the SDP's optimum, raised by the margin 1e-6 (3.5e-6 relative measured) and
    # SCS's 1e-9
    at = _analysis_mu(A, B, R, K, out["alpha"])
    assert at <= kq.max() <= at * (1 + 1e-5)
    # over the multipliers: Brent's 10 steps to 0.05 on log alpha lose far less than 0.1 % (2e-6 measured)
    grid = [_analysis_mu(A, B, R, K, alpha) for alpha in np.geomspace(0.05, 3.9, 31)]
    assert kq.max() <= min(grid) * (1 + 1e-3)
    assert not out["holds"] and out["reference_scale"] == 1.0 / max(out["bound"])


def test_an_ellipsoid_failing_the_re_check_is_no_guarantee(monkeypatch):
    """The solver's point goes through ``ellipsoid_invariance``, which must come out strictly negative."""
    import heli_lmi_ros.certify.continuous as continuous

    cl = ClosedLoop(np.array([[-1.0]]), np.array([[1.0]]), np.eye(1), np.zeros((1, 1)))
    failed = {
        "holds": False,
        "reason": "solver ellipsoid fails the invariance re-check",
        "bound": None,
        "reference_scale": 0.0,
    }
    for margin in (0.0, 0.5):  # on the limit, and positive
        monkeypatch.setattr(continuous, "ellipsoid_invariance", lambda *args, v=margin: v)
        assert invariant_set_guarantee(cl, np.array([[0.6]]), np.array([[0.5]]), np.array([[4.0]])) == failed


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


#: Stabilising gains of :func:`_two_inputs` (on x and the integrals) and its tilted step set.
K2 = np.array([[-3.0, 0.2, 4.0, 0.0], [0.1, -2.0, 0.0, 3.0]])
R2 = np.array([[2.0, 0.3], [0.3, 1.0]])


def _two_inputs(A: np.ndarray, leak: float = 0.0) -> TrackingSystem:
    """``x' = A x + u`` tracking both states, integrals ``xi' = r - x - leak xi``."""
    return TrackingSystem(
        A_a=np.block([[A, np.zeros((2, 2))], [-np.eye(2), -leak * np.eye(2)]]),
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


def _extended(sys, K, L, omega):
    """The loop driven by the reference models from a constant target: ``Z' = F Z + G``, ``u = Cu Z c``."""
    cl = closed_loop(sys, K, L)
    A_r, B_r, C_r = state_space(omega)
    N, p = cl.A.shape[0], omega.size
    F = np.block([[cl.A, cl.B @ C_r], [np.zeros((2 * p, N)), A_r]])
    return F, np.vstack([np.zeros((N, p)), B_r]), np.hstack([K, L @ C_r])


def _Z(F, G, t):
    """``Z(t) = int_0^t e^{F s} G ds`` on a uniform grid t from 0 (one matrix exponential), shape (T, nz, p)."""
    nz, p = G.shape
    M = np.zeros((nz + p, nz + p))
    M[:nz, :nz], M[:nz, nz:] = F, G
    step = expm(M * (t[1] - t[0]))
    X, out = np.vstack([np.zeros((nz, p)), np.eye(p)]), np.empty((t.size, nz, p))
    for k in range(t.size):
        out[k] = X[:nz]
        X = step @ X
    return out


def _lyapunov_tail(F, G, Cu, R, T):
    """``||Cu_i Z_inf R^-1/2|| + sqrt(Cu_i P^-1 Cu_i^T) sqrt(lambda_max(E^T P E))``, ``F^T P + P F = -I``.

    E = (Z(T) - Z_inf) R^-1/2 (symmetric square root): the bound on every ``||h_i(t) R^-1/2||``, t >= T,
    since ``Z(t) - Z_inf = e^{F (t - T)} (Z(T) - Z_inf)`` and ``x^T P x`` decays along the loop.
    """
    Si = np.linalg.inv(sqrtm(R).real)
    P = solve_continuous_lyapunov(F.T, -np.eye(F.shape[0]))
    Z_inf = -np.linalg.solve(F, G)
    E = (_Z(F, G, np.array([0.0, T]))[1] - Z_inf) @ Si
    gain = np.sqrt(np.einsum("in,ni->i", Cu, np.linalg.solve(P, Cu.T)))
    return np.linalg.norm(Cu @ Z_inf @ Si, axis=1) + gain * math.sqrt(np.linalg.eigvalsh(E.T @ P @ E).max())


def test_step_set_worst_case_at_its_defaults_is_the_brute_force_grid_peak():
    """An overshooting loop (peaks at 1.4 s and 2.5 s, after the first 1 s block) on the default 1 ms grid."""
    sys = _two_inputs(np.array([[-0.1, 0.3], [0.0, -0.2]]))
    L, omega = np.array([[2.0, -0.5], [0.5, 2.0]]), np.array([1.2, 0.6])
    wc = step_set_worst_case(sys, K2, L, R2, omega)
    F, G, Cu = _extended(sys, K2, L, omega)
    t = 1e-3 * np.arange(round(wc.horizon * 1e3) + 1)
    H = Cu @ _Z(F, G, t)  # (T, m, p)
    val = np.linalg.norm(H @ np.linalg.inv(sqrtm(R2).real), axis=2)
    k = np.argmax(val, axis=0)
    assert wc.dt == 1e-3 and np.all(wc.t_peak > 1.0)
    np.testing.assert_allclose(wc.peak, val.max(axis=0), rtol=1e-9)
    np.testing.assert_allclose(wc.t_peak, t[k], rtol=0, atol=1e-9)
    for i in range(2):  # the worst target is on the boundary of E(R) and attains the peak there
        c = wc.c_worst[i]
        assert c @ R2 @ c == pytest.approx(1.0, rel=1e-12)
        assert abs(H[k[i], i] @ c) == pytest.approx(wc.peak[i], rel=1e-9)
    # the grid runs in whole seconds until the tail bound is within tol of the peak, and no longer
    tol = 1e-6 * max(1.0, float(np.abs(Cu @ np.linalg.solve(F, G) @ np.linalg.inv(cholesky(R2))).max()))
    assert wc.horizon == round(wc.horizon) and wc.horizon > 2.0
    assert np.all(_lyapunov_tail(F, G, Cu, R2, wc.horizon) <= wc.peak + tol)
    assert not np.all(_lyapunov_tail(F, G, Cu, R2, wc.horizon - 1.0) <= wc.peak + tol)
    # the inter-sample term: dt^2 / 8 of the curvature, tiny on this grid, and the tail below it
    assert np.all(wc.peak < wc.bound) and np.all(wc.bound <= wc.peak * (1 + 1e-5))


@pytest.mark.parametrize(
    ("dt", "gain", "omega"),
    [
        (0.02, 0.0, (3.0, 1.5)),
        (0.5, 0.0, (3.0, 1.5)),
        (0.02, 1.0, (3.0, 1.5)),
        (0.02, 0.0, (1.0, 0.5)),
        (0.5, 30.0, (0.7, 0.4)),
    ],
)
def test_the_inter_sample_term_bounds_the_second_derivative(dt, gain, omega):
    """``bound - peak = dt^2 / 8 c_i``: c_i bounds ``sup ||h_i''||``, by the interval growth at each left end.

    The referee: ``h''(t) = Cu F Z'(t)``, ``Z'(t) = e^{F t} G``, sampled 40 times per interval, and the
    curvature bound as documented, ``c_i = max_k ||h_i''(t_k)|| + E_i ||Z'(t_k)||`` over the left ends
    t_k, with ``E_i = sup_{s <= dt} ||(Cu F)_i (e^{F s} - I)||`` sampled on 2001 points (the module's
    sub-grid bound exceeds that sup by at most ``0.0102 sup_s ||(Cu F)_i e^{F s}||``).  With L = 0 the
    command starts with zero curvature, so its largest ``||h_i''||`` lies inside the response; the bound's
    largest term lies inside a 1 s block, not at its start, for the slow references (at 0.2 s on the
    0.02 s grid with L = 0; at 3.5 s on the 0.5 s grid with L = 30, where ``||Z'||`` peaks).
    """
    sys, omega = _two_inputs(np.array([[-1.0, 0.5], [0.0, -2.0]])), np.array(omega)
    L = gain * np.array([[1.0, 0.5], [0.0, 1.0]])
    wc = step_set_worst_case(sys, K2, L, R2, omega, dt=dt)
    F, G, Cu = _extended(sys, K2, L, omega)
    Si = np.linalg.inv(sqrtm(R2).real)
    t = dt / 40 * np.arange(round(wc.horizon / dt) * 40 + 1)
    Z = _Z(F, G, t)
    Zd = (F @ Z + G) @ Si
    h2 = np.linalg.norm(Cu @ F @ Zd, axis=2)
    if gain == 0.0:
        assert np.all(np.argmax(h2, axis=0) > 0)
    curv = (wc.bound - wc.peak) * 8.0 / dt**2
    assert np.all(h2.max(axis=0) <= curv)
    s = np.linspace(0.0, dt, 2001)
    E_s = np.array([Cu @ F @ expm(F * sk) for sk in s])  # (Cu F) e^{F s}
    grow = np.linalg.norm(E_s - Cu @ F, axis=2).max(axis=0)
    reach = np.linalg.norm(E_s, axis=2).max(axis=0)
    left = slice(0, -1, 40)  # the left ends t_k = k dt
    zd = np.linalg.norm(Zd[left], 2, axis=(1, 2))
    lower = (h2[left] + grow * zd[:, None]).max(axis=0)
    upper = (h2[left] + (grow + 0.0102 * reach) * zd[:, None]).max(axis=0)
    assert np.all(lower * (1 - 1e-9) <= curv) and np.all(curv <= upper * (1 + 1e-9))
    assert np.all(np.linalg.norm(Cu @ Z @ Si, axis=2).max(axis=0) <= wc.bound)  # the command itself, densely


def test_a_loop_unsettled_at_the_horizon_cap_is_bounded_by_its_lyapunov_tail():
    """Plant poles at -0.01 and -0.015 (no feedback on x): the tail stays above the peak past the 600 s cap."""
    sys = _two_inputs(np.array([[-0.01, 0.005], [0.0, -0.015]]), leak=1.0)
    K, L, omega = np.zeros((2, 4)), np.array([[1.0, 0.4], [-0.3, 0.8]]), np.array([2.0, 1.0])
    F, G, Cu = _extended(sys, K, L, omega)
    at_default = step_set_worst_case(sys, K, L, R2, omega)
    for cap, wc in ((600.0, at_default), (3.0, step_set_worst_case(sys, K, L, R2, omega, max_horizon=3.0))):
        assert wc.horizon == cap
        # 6e5 products of the one-step map against one exponential: 2.5e-11 measured at 600 s
        np.testing.assert_allclose(wc.bound, _lyapunov_tail(F, G, Cu, R2, cap), rtol=1e-9)
        assert np.all(wc.bound > 3.0 * wc.peak)


def test_certify_on_two_inputs_bounds_the_step_set_and_the_ellipsoid():
    # x' = A x + u tracking both states; E(P) from a Lyapunov equation; the spectral norms by scipy's sqrtm
    sys, K, R = _two_inputs(np.array([[-1.0, 0.5], [0.0, -2.0]])), K2, R2
    L, omega = np.array([[1.0, 0.5], [0.0, 1.0]]), np.array([3.0, 1.5])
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
