"""Stability margins (heli_lmi_ros.certify.margins) against closed forms, closed-loop eigenvalues and python-control.

The delay loops (first order or integrator behind a shift register, the heli-like 4x4 loop) have Jordan blocks at z = 0,
which the module's Schur-form frequency responses must handle exactly.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.linalg import block_diag, solve_discrete_are
from scipy.optimize import brentq, minimize, minimize_scalar
from scipy.signal import cont2discrete

from heli_lmi_ros.certify import margins
from heli_lmi_ros.certify.continuous import ClosedLoop, hinf_norm
from heli_lmi_ros.certify.margins import disk_margin, first_instability, loop_at_a_time

# Tolerances.  Crossover frequencies are refined by brentq to ~1e-15 relative, so closed-form margins agree to
# ~1e-12; RTOL leaves room for the eigenvalue/solve round-off of a few states.
RTOL = 1e-9


def _db(k):
    return 20.0 * math.log10(k)


def _closed(A, B, C, D, gains):
    """Close all loops with ``u = -diag(gains) y``.

    All loops closed with ``u = -diag(gains) y``: ``A - B K (I + D K)^-1 C`` (the push-through form, not the module's
    ``(I + K D)^-1 K C``); complex gains give a complex closed loop.
    """
    K = np.diag(np.asarray(gains))
    return A - B @ K @ np.linalg.solve(np.eye(K.shape[0]) + D @ K, C)


def _stable(Acl, Ts):
    ev = np.linalg.eigvals(Acl)
    return bool(np.abs(ev).max() < 1.0) if Ts > 0 else bool(ev.real.max() < 0.0)


def _gains(m, i, k):
    g = np.ones(m)
    g[i] = k
    return g


def _ss_siso(num, den):
    """Controllable canonical realisation of num(s)/den(s) (proper, monic den), as 2-D arrays."""
    from scipy.signal import tf2ss

    A, B, C, D = tf2ss(num, den)
    return A, B, C, D


def _sampled_integrator_delay(K, d):
    """``L(z) = K z^-d / (z - 1)``: an integrator behind a d-sample shift register, n = d + 1 states."""
    n = d + 1
    A = np.zeros((n, n))
    A[0, 0] = 1.0
    B = np.zeros((n, 1))
    if d == 0:
        B[0, 0] = K
    else:
        A[0, d] = K  # x[n+1] = x[n] + K q_d[n]
        B[1, 0] = 1.0  # q_1[n+1] = u[n]
        for j in range(1, d):
            A[j + 1, j] = 1.0  # q_{j+1}[n+1] = q_j[n]
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, B, C, np.zeros((1, 1))


def _lag_delay(K, p, d):
    """Build a first-order lag behind a shift register.

    ``L(z) = K (1 - p) z^-d / (z - p)``: a unit-DC-gain first-order lag (pole p) behind a d-sample shift register (a
    nilpotent Jordan block), times K; n = d + 1 states.
    """
    A, B, C, D = _sampled_integrator_delay(K * (1.0 - p), d)
    A[0, 0] = p
    return A, B, C, D


def _siso_disk_alpha(L_of_theta):
    """Compute a SISO disk margin independently, from the analytic L(theta).

    Independent SISO disk margin ``1 / max |1 / (1 + L) - 1/2|`` over theta in (0, pi] (a 200000-point grid, then a
    bounded scalar search between the best point's neighbours).
    """
    th = np.linspace(0.0, math.pi, 200001)[1:]  # not theta = 0: an integrator's pole

    def f(t):
        return abs(1.0 / (1.0 + L_of_theta(t)) - 0.5)

    v = f(th)
    k = int(np.argmax(v))
    lo, hi = th[max(k - 1, 0)], th[min(k + 1, th.size - 1)]
    res = minimize_scalar(lambda t: -f(t), bounds=(lo, hi), method="bounded", options={"xatol": 1e-13})
    return 1.0 / max(float(v[k]), -float(res.fun))


def _heli_delay_loop(delay=2, Ts=0.01):
    """Build a heli-like 4x4 discrete loop with servos and delay lines.

    A heli-like 4x4 discrete loop: a coupled continuous plant (two attitude axes with body rate, angle and velocity,
    heave, yaw, a 3 %-damped airframe mode) behind first-order servos, zero-order-hold discretised, behind a
    ``delay``-sample shift register per channel (Jordan blocks at z = 0), with integrators of four outputs, closed by a
    discrete LQR ``u = -K x``: ``L(z) = K (zI - A)^-1 B``, D = 0.
    """

    def axis(M):  # body rate, angle, velocity
        return np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -9.81, -0.1]]), np.array([[M], [0.0], [0.0]])

    (A1, b1), (A2, b2) = axis(30.0), axis(45.0)
    Ap = block_diag(A1, A2, [[-0.8, 0.0], [1.0, 0.0]], [[-1.5, 0.0], [1.0, 0.0]], [[0.0, 1.0], [-324.0, -1.08]])
    Bp = np.zeros((12, 4))
    Bp[:3, :1], Bp[3:6, 1:2], Bp[6, 2], Bp[8, 3] = b1, b2, 8.0, 6.0
    Bp[11] = [4.0, -3.0, 2.0, 1.0]
    Ap[[0, 3], 10] = [3.0, -2.0]
    Ap[0, 3], Ap[3, 0], Ap[6, 8] = 0.3, -0.2, 0.1
    tau = 0.03  # servos
    Ac = np.block([[Ap, Bp], [np.zeros((4, 12)), -np.eye(4) / tau]])
    Bc = np.vstack([np.zeros((12, 4)), np.eye(4) / tau])
    Ad, Bd, *_ = cont2discrete((Ac, Bc, np.eye(16), np.zeros((16, 4))), Ts, method="zoh")
    n, nd = 16, 4 * delay
    A = np.zeros((n + nd + 4, n + nd + 4))
    B = np.zeros((n + nd + 4, 4))
    A[:n, :n] = Ad
    for ch in range(4):
        first = n + ch * delay
        B[first, ch] = 1.0
        for j in range(delay - 1):
            A[first + j + 1, first + j] = 1.0
        A[:n, first + delay - 1] = Bd[:, ch]
    for j, s in enumerate((2, 5, 7, 9)):  # integrators of the velocities, height and heading
        A[n + nd + j, n + nd + j] = 1.0
        A[n + nd + j, s] = Ts
    Q = np.diag(np.r_[np.ones(n), np.zeros(nd), np.full(4, 20.0)])
    R = 10.0 * np.eye(4)
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return A, B, K, np.zeros((4, 4)), Ts


def _mimo_loop(seed, Ts, m=4, extra=4):
    """Build a heli-like MIMO loop with integrators and lightly damped modes.

    A heli-like loop: m integrators (s = 0 or z = 1) whose DC gain matrix is near I (so that some loop gain stabilises),
    ``extra`` lightly damped modes coupled into them, D != 0; scaled down until nominally stable.
    """
    rng = np.random.default_rng(seed)
    n = m + extra
    A = np.zeros((n, n))
    if Ts > 0:
        A[:m, :m] = np.eye(m)
        for j in range(m, n, 2):
            th, r = 0.3 + 0.2 * j, 0.97 ** (j - m + 1)
            A[j : j + 2, j : j + 2] = r * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    else:
        for j in range(m, n, 2):
            w0, z = 2.0 + j, 0.05
            A[j : j + 2, j : j + 2] = [[0.0, 1.0], [-w0 * w0, -2 * z * w0]]
    A[:m, m:] = 0.3 * rng.normal(size=(m, extra))
    C = rng.normal(size=(m, n))
    B = rng.normal(size=(n, m))
    B[:m] = np.linalg.solve(C[:, :m], np.eye(m) + 0.3 * rng.normal(size=(m, m)))
    D = 0.1 * rng.normal(size=(m, m))
    for g in 0.7 ** np.arange(20):  # the largest loop gain (x 0.7 steps) whose nominal loop is stable
        if _stable(_closed(A, g * B, C, g * D, np.ones(m)), Ts):
            return A, g * B, C, g * D
    raise AssertionError("no stable loop gain found for this seed")


# 2x2 discrete loop (Ts = 0.05 s): two integrators at z = 1, a coupled lightly damped mode, D != 0.  Channel 2
# has both an up margin (at the Nyquist frequency) and a down margin.
TS2 = 0.05
A2 = np.array(
    [[1.0, 0.0, -0.08, 0.024], [0.0, 1.0, -0.166, 0.066], [0.0, 0.0, 0.801, -0.548], [0.0, 0.0, 0.548, 0.801]]
)
B2 = np.array([[0.343, -0.136], [0.129, 0.075], [-0.118, -0.259], [-0.61, 0.423]])
C2 = np.array([[-0.048, 2.522, 0.826, 0.278], [-0.657, 1.392, -0.506, 1.57]])
D2 = np.array([[-0.08, 0.037], [-0.305, 0.469]])


# --------------------------------------------------------------------------------------------------
# Loop at a time: closed forms
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [0.5, 2.0, 10.0])
def test_type1_second_order_loop(k):
    """L(s) = k / (s (s + 1)): stable for every k > 0; |L| = 1 at w^2 = (sqrt(1 + 4 k^2) - 1) / 2, PM = 90 - atan(w)."""
    A = np.array([[0.0, 1.0], [0.0, -1.0]])
    r = loop_at_a_time(A, np.array([[0.0], [k]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)), 0.0)[0]
    wc = math.sqrt((math.sqrt(1.0 + 4.0 * k * k) - 1.0) / 2.0)
    assert r["gain_margin_up_db"] == math.inf
    assert r["gain_margin_down_db"] == -math.inf
    assert math.isnan(r["gain_margin_up_rad_s"]) and math.isnan(r["gain_margin_down_rad_s"])
    assert r["crossover_rad_s"] == pytest.approx(wc, rel=RTOL)
    assert r["phase_margin_deg"] == pytest.approx(90.0 - math.degrees(math.atan(wc)), rel=RTOL)


@pytest.mark.parametrize("k", [1.0, 2.0, 6.0])
def test_third_order_lag(k):
    """A third-order lag has its margins in closed form.

    L(s) = k / (s + 1)^3: -180 degrees at w = sqrt(3), where |L| = k / 8, so GM = 8 / k; |L| = 1 at w = sqrt(k^(2/3) -
    1) (none for k <= 1), PM = 180 - 3 atan(w).
    """
    A, B, C, D = _ss_siso([k], np.poly([-1.0, -1.0, -1.0]))
    r = loop_at_a_time(A, B, C, D, 0.0)[0]
    assert r["gain_margin_up_db"] == pytest.approx(_db(8.0 / k), rel=RTOL)
    assert r["gain_margin_up_rad_s"] == pytest.approx(math.sqrt(3.0), rel=RTOL)
    assert r["gain_margin_down_db"] == -math.inf
    if k <= 1.0:
        assert r["phase_margin_deg"] == math.inf and math.isnan(r["crossover_rad_s"])
    else:
        wc = math.sqrt(k ** (2.0 / 3.0) - 1.0)
        assert r["crossover_rad_s"] == pytest.approx(wc, rel=RTOL)
        assert r["phase_margin_deg"] == pytest.approx(180.0 - 3.0 * math.degrees(math.atan(wc)), rel=RTOL)


@pytest.mark.parametrize(("K", "d"), [(0.3, 0), (0.3, 1), (0.3, 2), (0.1, 5)])
def test_sampled_integrator_with_delay(K, d):
    """L(z) = K z^-d / (z - 1), Ts = 0.1 s.

    With theta = w Ts: |L| = K / (2 sin(theta/2)) and angle L = -(d + 1/2) theta - pi/2.  Gain crossover theta_c = 2
    asin(K/2), PM = 90 deg - (d + 1/2) theta_c; phase crossover theta = pi / (2 d + 1) (the Nyquist frequency for d =
    0), GM = 2 sin(pi / (4 d + 2)) / K.
    """
    Ts = 0.1
    r = loop_at_a_time(*_sampled_integrator_delay(K, d), Ts)[0]
    th_c, th_180 = 2.0 * math.asin(K / 2.0), math.pi / (2 * d + 1)
    assert r["gain_margin_up_db"] == pytest.approx(_db(2.0 * math.sin(th_180 / 2.0) / K), rel=RTOL)
    assert r["gain_margin_up_rad_s"] == pytest.approx(th_180 / Ts, rel=RTOL)
    assert r["gain_margin_down_db"] == -math.inf  # an integrator: stable down to k -> 0
    assert r["crossover_rad_s"] == pytest.approx(th_c / Ts, rel=RTOL)
    assert r["phase_margin_deg"] == pytest.approx(90.0 - math.degrees((d + 0.5) * th_c), rel=RTOL)


@pytest.mark.parametrize(("K", "p", "d"), [(2.0, 0.9, 1), (3.0, 0.8, 2), (1.5, 0.95, 5)])
def test_first_order_lag_with_delay(K, p, d):
    """A first-order lag behind a delay line has its margins in closed form.

    L(z) = K (1 - p) z^-d / (z - p), Ts = 0.01 s, theta = w Ts: |L| = K (1 - p) / |e^(j theta) - p| and angle L = -d
    theta - atan2(sin theta, cos theta - p).  Gain crossover: cos theta_c = (1 + p^2 - K^2 (1 - p)^2) / (2 p).  Phase
    crossover: Im(e^(j (d+1) theta) - p e^(j d theta)) = 0, i.e. cos theta = p / 2 for d = 1 and 4 c^2 - 2 p c - 1 = 0
    (c = cos theta) for d = 2; for d = 5 the analytic phase's root (brentq).  GM = |e^(j theta) - p| / (K (1 - p))
    there; the lag is stable for every k < 1.
    """
    Ts = 0.01
    r = loop_at_a_time(*_lag_delay(K, p, d), Ts)[0]
    if d == 1:
        th = math.acos(p / 2.0)
    elif d == 2:
        th = math.acos((p + math.sqrt(p * p + 4.0)) / 4.0)
    else:
        th = brentq(lambda t: d * t + math.atan2(math.sin(t), math.cos(t) - p) - math.pi, 1e-9, math.pi, xtol=1e-15)
    gm = math.sqrt(1.0 - 2.0 * p * math.cos(th) + p * p) / (K * (1.0 - p))
    assert r["gain_margin_up_db"] == pytest.approx(_db(gm), rel=RTOL)
    assert r["gain_margin_up_rad_s"] == pytest.approx(th / Ts, rel=RTOL)
    assert r["gain_margin_down_db"] == -math.inf
    th_c = math.acos((1.0 + p * p - K * K * (1.0 - p) ** 2) / (2.0 * p))
    lag = d * th_c + math.atan2(math.sin(th_c), math.cos(th_c) - p)
    assert r["crossover_rad_s"] == pytest.approx(th_c / Ts, rel=RTOL)
    assert r["phase_margin_deg"] == pytest.approx(180.0 - math.degrees(lag), rel=RTOL)


def test_conditionally_stable_loop_has_both_gain_margins():
    """L(s) = k (s + 1)^2 / (s^3 (s + a)^2), three integrators.

    On s = j w the characteristic polynomial s^5 + 2a s^4 + a^2 s^3 + k s^2 + 2k s + k vanishes iff u = w^2 solves u^2 +
    (4a - a^2 - 1) u + a^2 = 0 and k = (a^2 u - u^2) / 2: for a = 10 the loop is stable for 82.9 < k < 1206.6 only.
    """
    a, k = 10.0, 300.0
    A, B, C, D = _ss_siso(k * np.array([1.0, 2.0, 1.0]), np.poly([0.0, 0.0, 0.0, -a, -a]))
    r = loop_at_a_time(A, B, C, D, 0.0)[0]
    b = 4.0 * a - a * a - 1.0
    u_lo, u_hi = ((-b - s * math.sqrt(b * b - 4.0 * a * a)) / 2.0 for s in (1.0, -1.0))
    u_lo, u_hi = min(u_lo, u_hi), max(u_lo, u_hi)
    k_lo, k_hi = ((a * a * u - u * u) / 2.0 for u in (u_lo, u_hi))
    assert r["gain_margin_up_db"] == pytest.approx(_db(k_hi / k), rel=RTOL)
    assert r["gain_margin_down_db"] == pytest.approx(_db(k_lo / k), rel=RTOL)
    assert r["gain_margin_up_rad_s"] == pytest.approx(math.sqrt(u_hi), rel=RTOL)
    assert r["gain_margin_down_rad_s"] == pytest.approx(math.sqrt(u_lo), rel=RTOL)
    for gain, stable in ((k_lo * (1 - 1e-6), False), (k_lo * (1 + 1e-6), True), (k_hi * (1 - 1e-6), True)):
        assert _stable(_closed(A, B, C, D, [gain / k]), 0.0) is stable
    assert not _stable(_closed(A, B, C, D, [k_hi * (1 + 1e-6) / k]), 0.0)


# --------------------------------------------------------------------------------------------------
# Loop at a time: the margins are where the eigenvalues cross, for MIMO loops with the other loops closed
# --------------------------------------------------------------------------------------------------


def _check_margins_by_eigenvalues(A, B, C, D, Ts, res):
    """Check each margin against the test's own closed-loop eigenvalues.

    Each finite margin: stable just inside (1e-5 relative), unstable just outside, stable at 200 log-spaced gains
    between 1 and it (the nearest loss of stability), all from the test's own closed loop.
    """
    m = D.shape[0]
    finite = 0
    for i, r in enumerate(res):
        for key, sign in (("gain_margin_up_db", 1.0), ("gain_margin_down_db", -1.0)):
            g = r[key]
            if not math.isfinite(g):
                inner = np.logspace(0.0, sign * 6.0, 200)[1:]  # stable on the whole scanned range
                assert all(_stable(_closed(A, B, C, D, _gains(m, i, kk)), Ts) for kk in inner), (i, key)
                continue
            finite += 1
            k = 10.0 ** (g / 20.0)
            assert _stable(_closed(A, B, C, D, _gains(m, i, k * (1.0 - sign * 1e-5))), Ts), (i, key)
            assert not _stable(_closed(A, B, C, D, _gains(m, i, k * (1.0 + sign * 1e-5))), Ts), (i, key)
            inner = np.logspace(0.0, math.log10(k), 200)[1:-1]
            assert all(_stable(_closed(A, B, C, D, _gains(m, i, kk)), Ts) for kk in inner), (i, key)
    return finite


def test_discrete_2x2_gain_margins_by_eigenvalues():
    res = loop_at_a_time(A2, B2, C2, D2, TS2)
    assert _check_margins_by_eigenvalues(A2, B2, C2, D2, TS2, res) == 3
    assert res[1]["gain_margin_up_rad_s"] == pytest.approx(math.pi / TS2, rel=RTOL)  # the Nyquist end
    assert math.isfinite(res[1]["gain_margin_down_db"])


@pytest.mark.parametrize(("seed", "Ts"), [(2, 0.0), (4, 0.0), (0, 0.02), (7, 0.02)])
def test_heli_like_4x4_gain_margins_by_eigenvalues(seed, Ts):
    A, B, C, D = _mimo_loop(seed, Ts)
    res = loop_at_a_time(A, B, C, D, Ts)
    assert len(res) == 4
    assert _check_margins_by_eigenvalues(A, B, C, D, Ts, res) >= 1


@pytest.fixture(scope="module")
def delay_loop():
    """The heli-like 4x4 loop with 2-sample delay lines, its loop-at-a-time and disk margins."""
    A, B, C, D, Ts = _heli_delay_loop()
    return A, B, C, D, Ts, loop_at_a_time(A, B, C, D, Ts), disk_margin(A, B, C, D, Ts)


def test_heli_delay_loop_margins_by_eigenvalues(delay_loop):
    """The heli-like loop with delay lines has its margins where the eigenvalues cross.

    Servos, delay lines (Jordan blocks at z = 0), output integrators, LQR: every finite margin is where the eigenvalues
    cross; its phase margins are at |L_i| = 1, L_i evaluated by the test from the full MIMO response (a dense solve) as
    L_ii - L_ir (I + L_rr)^-1 L_ri.
    """
    A, B, C, D, Ts, res, _ = delay_loop
    assert _check_margins_by_eigenvalues(A, B, C, D, Ts, res) >= 4
    for i, r in enumerate(res):
        assert 0.0 < r["phase_margin_deg"] < 90.0
        z = np.exp(1j * r["crossover_rad_s"] * Ts)
        L = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B)
        o = [j for j in range(4) if j != i]
        Li = L[i, i] - L[i, o] @ np.linalg.solve(np.eye(3) + L[np.ix_(o, o)], L[o, i])
        assert abs(Li) == pytest.approx(1.0, rel=1e-9)
        assert r["phase_margin_deg"] == pytest.approx(180.0 - math.degrees(abs(np.angle(Li))), rel=1e-9)


def test_phase_margin_is_the_angle_to_minus_one_at_the_crossover():
    """The phase margin is the angle to -1 at the gain crossover.

    At the reported crossover |L_i| = 1 and |180 - |angle L_i|| is the phase margin; L_i is evaluated by the test from
    the full MIMO response, L_i = L_ii - L_ir (I + L_rr)^-1 L_ri.
    """
    res = loop_at_a_time(A2, B2, C2, D2, TS2)
    for i, r in enumerate(res):
        z = np.exp(1j * r["crossover_rad_s"] * TS2)
        L = C2 @ np.linalg.solve(z * np.eye(4) - A2, B2) + D2
        o = 1 - i
        Li = L[i, i] - L[i, o] * L[o, i] / (1.0 + L[o, o])
        assert abs(Li) == pytest.approx(1.0, rel=1e-9)
        assert r["phase_margin_deg"] == pytest.approx(180.0 - math.degrees(abs(np.angle(Li))), rel=1e-9)


# --------------------------------------------------------------------------------------------------
# Disk margin
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("K", [0.2, 0.5, 1.5])
def test_disk_margin_of_a_sampled_integrator(K):
    """A sampled integrator has its disk margin in closed form.

    L(z) = K / (z - 1): |S - 1/2| = |z - 1 - K| / (2 |z - 1 + K|) peaks at z = -1 (w = pi/Ts) at (2 + K) / (2 (2 - K)),
    so alpha = 2 (2 - K) / (2 + K); the disk's gain margin equals the exact GM 2/K.
    """
    Ts = 0.1
    r = disk_margin(np.eye(1), K * np.eye(1), np.eye(1), np.zeros((1, 1)), Ts)
    alpha = 2.0 * (2.0 - K) / (2.0 + K)
    assert r["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert r["alpha_upper"] == pytest.approx(alpha, rel=1e-12)
    assert r["omega_rad_s"] == pytest.approx(math.pi / Ts, rel=1e-12)
    assert r["gain_margin_db"] == pytest.approx(_db(2.0 / K), rel=1e-12)
    assert r["phase_margin_deg"] == pytest.approx(math.degrees(2.0 * math.atan(alpha / 2.0)), rel=1e-12)


@pytest.mark.parametrize(
    "loop",
    [("lag", 2.0, 0.9, 1), ("lag", 3.0, 0.8, 2), ("lag", 1.5, 0.95, 5), ("integrator", 0.3, 0.0, 2)],
)
def test_siso_disk_margin_of_delay_loops(loop):
    """SISO delay loops have the disk margin of their analytic response.

    The first-order lag and the integrator behind a shift register: alpha against an independent maximum of |S - 1/2|
    from the analytic L(theta) (dense grid, then a scalar search), to the zoom's resolution on the sharp peak of the GM
    1.05 dB loop (2e-9); a 1x1 structure has no gap.
    """
    kind, K, p, d = loop
    Ts = 0.01
    if kind == "lag":
        sysargs = _lag_delay(K, p, d)

        def L(t):
            return K * (1.0 - p) * np.exp(-1j * d * t) / (np.exp(1j * t) - p)

    else:
        sysargs = _sampled_integrator_delay(K, d)

        def L(t):
            return K * np.exp(-1j * d * t) / (np.exp(1j * t) - 1.0)

    r = disk_margin(*sysargs, Ts)
    assert r["alpha"] == pytest.approx(_siso_disk_alpha(L), rel=1e-8)
    assert r["alpha_upper"] == pytest.approx(r["alpha"], rel=1e-12)


def test_disk_margin_of_an_integrator_is_two():
    """L(s) = k / s: S - 1/2 = (s - k) / (2 (s + k)) is all-pass with gain 1/2, so alpha = 2: GM inf, PM 90.

    The computed alpha may fall short of 2 by round-off (never rounded up: it is a lower bound), so the gain margin is
    only huge.
    """
    r = disk_margin(np.zeros((1, 1)), 3.0 * np.eye(1), np.eye(1), np.zeros((1, 1)), 0.0)
    assert r["alpha"] == pytest.approx(2.0, rel=1e-12)
    assert r["gain_margin_db"] > 200.0
    assert r["phase_margin_deg"] == pytest.approx(90.0, rel=1e-12)


@pytest.mark.parametrize("k", [1.0, 4.0])
def test_siso_disk_margin_is_inverse_hinf_norm(k):
    """A SISO disk margin is the inverse H-infinity norm of S - 1/2.

    SISO: mu = |.|, so alpha = 1 / ||S - 1/2||_inf, the norm here by the BBBS Hamiltonian iteration (certify.hinf_norm,
    2e-8 relative) of S - 1/2 = (A - B C, B, -C, 1/2) for L = k / (s + 1)^3.
    """
    A, B, C, D = _ss_siso([k], np.poly([-1.0, -1.0, -1.0]))
    r = disk_margin(A, B, C, D, 0.0)
    norm, w_peak = hinf_norm(ClosedLoop(A - B @ C, B, -C, np.array([[0.5]])))
    assert r["alpha"] == pytest.approx(1.0 / norm, rel=1e-7)
    assert r["alpha_upper"] == pytest.approx(r["alpha"], rel=1e-12)  # a 1x1 structure: no gap
    assert r["omega_rad_s"] == pytest.approx(w_peak, rel=1e-3)


def _disk_perturbations(alpha, m, rng, samples=100):
    """Gains f = (2 + delta) / (2 - delta) with |delta| = alpha: all real corners, then random complex phases."""
    corners = [np.array(c) for c in itertools.product([-alpha, alpha], repeat=m)]
    phases = [alpha * np.exp(1j * rng.uniform(-math.pi, math.pi, m)) for _ in range(samples)]
    return [(2.0 + dl) / (2.0 - dl) for dl in corners + phases]


@pytest.fixture(scope="module")
def mimo_cases():
    """Two heli-like 4x4 loops (continuous and discrete) with their disk and loop-at-a-time margins."""
    out = []
    for seed, Ts in ((2, 0.0), (0, 0.02)):
        A, B, C, D = _mimo_loop(seed, Ts)
        out.append((A, B, C, D, Ts, disk_margin(A, B, C, D, Ts), loop_at_a_time(A, B, C, D, Ts)))
    return out


def test_mimo_disk_margin_bounds(mimo_cases, rng):
    """The mu bounds bracket and meet, and the disk is stable.

    mu lower <= mu upper bound, and they meet at the peak here; every simultaneous disk perturbation with |delta_i| =
    0.999 alpha keeps the loop stable: the 16 real gain corners and 100 random complex gains (a complex closed loop: the
    disk theorem holds for constant complex gains too).
    """
    for A, B, C, D, Ts, dm, _ in mimo_cases:
        assert 0.0 < dm["alpha"] <= dm["alpha_upper"] * (1.0 + 1e-12)
        assert dm["alpha_upper"] <= dm["alpha"] * (1.0 + 1e-4)  # the bounds meet at the peak
        for f in _disk_perturbations(0.999 * dm["alpha"], 4, rng):
            assert _stable(_closed(A, B, C, D, f), Ts)


def test_heli_delay_loop_disk_margin(delay_loop, rng):
    """The heli-like loop with delay lines has meeting mu bounds and a stable disk.

    The bounds meet (to 1e-9) on the loop with delay lines, and every simultaneous disk perturbation with |delta_i| =
    0.999 alpha keeps it stable.
    """
    A, B, C, D, Ts, _, dm = delay_loop
    assert dm["alpha_upper"] == pytest.approx(dm["alpha"], rel=1e-9)
    assert 0.0 < dm["alpha"] < 2.0
    for f in _disk_perturbations(0.999 * dm["alpha"], 4, rng):
        assert _stable(_closed(A, B, C, D, f), Ts)


def test_disk_margin_implies_loop_at_a_time_margins(mimo_cases, delay_loop):
    """The disk margin is within every loop-at-a-time margin.

    The disk covers single-channel perturbations: each channel's GM up >= the disk GM, GM down <= -disk GM, PM >= the
    disk PM (1e-9 relative: the loop-at-a-time values are exact, alpha a lower bound).
    """
    cases = [*mimo_cases, (A2, B2, C2, D2, TS2, disk_margin(A2, B2, C2, D2, TS2), loop_at_a_time(A2, B2, C2, D2, TS2))]
    A, B, C, D, Ts, lat, dm = delay_loop
    cases.append((A, B, C, D, Ts, dm, lat))
    for *_, dm, lat in cases:
        for r in lat:
            assert r["gain_margin_up_db"] >= dm["gain_margin_db"] * (1.0 - 1e-9)
            assert r["gain_margin_down_db"] <= -dm["gain_margin_db"] * (1.0 - 1e-9)
            assert r["phase_margin_deg"] >= dm["phase_margin_deg"] * (1.0 - 1e-9)


def _referee_omega(dm, Ts):
    """python-control's grid: 200 log-spaced points up to Nyquist (or 100 rad/s) plus our peak frequency."""
    top = math.pi / Ts if Ts > 0 else 100.0
    top *= 1.0 - 1e-9  # python-control warns at the Nyquist frequency itself
    return np.unique(np.concatenate([np.logspace(-3, math.log10(top), 200), [min(dm["omega_rad_s"], top)]]))


def test_python_control_referee_siso():
    """control.disk_margins on L = 2 / (s + 1)^3 and on K / (z - 1) (SISO needs no slycot)."""
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    A, B, C, D = _ss_siso([2.0], np.poly([-1.0, -1.0, -1.0]))
    for sysargs, Ts in (((A, B, C, D), 0.0), ((np.eye(1), 0.5 * np.eye(1), np.eye(1), np.zeros((1, 1))), 0.1)):
        dm = disk_margin(*sysargs, Ts)
        ref, ref_gm, ref_pm = control.disk_margins(control.ss(*sysargs, Ts), _referee_omega(dm, Ts))
        assert dm["alpha"] == pytest.approx(ref, rel=1e-6)
        assert dm["gain_margin_db"] == pytest.approx(ref_gm, rel=1e-6)
        assert dm["phase_margin_deg"] == pytest.approx(ref_pm, rel=1e-6)


def test_python_control_referee_mimo(mimo_cases):
    """python-control's disk margins referee the 4x4 loops.

    control.disk_margins (mu upper bound by SLICOT AB13MD) on the 4x4 loops, with our peak in its grid: its alpha is
    never below ours by more than the bounds' accuracy (ours would then miss a peak) and agrees to 1e-5.
    """
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    pytest.importorskip("slycot", reason="python-control needs slycot (AB13MD) for MIMO disk margins")
    for A, B, C, D, Ts, dm, _ in mimo_cases:
        ref, _, _ = control.disk_margins(control.ss(A, B, C, D, Ts), _referee_omega(dm, Ts))
        assert dm["alpha"] <= ref * (1.0 + 1e-6)
        assert dm["alpha"] == pytest.approx(ref, rel=1e-5)


def test_python_control_referee_delay_loop(delay_loop):
    """control.disk_margins on the heli-like loop with delay lines (Jordan blocks at z = 0), our peak in its grid."""
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    pytest.importorskip("slycot", reason="python-control needs slycot (AB13MD) for MIMO disk margins")
    A, B, C, D, Ts, _, dm = delay_loop
    ref, _, _ = control.disk_margins(control.ss(A, B, C, D, Ts), _referee_omega(dm, Ts))
    assert dm["alpha"] <= ref * (1.0 + 1e-6)
    assert dm["alpha"] == pytest.approx(ref, rel=1e-5)


# --------------------------------------------------------------------------------------------------
# The building blocks: Schur-form responses, the mu bounds, the gain walk, the grid
# --------------------------------------------------------------------------------------------------


def test_schur_response_is_exact_with_delay_lines(rng):
    """The Schur-form response is exact with a long delay line.

    A 20-sample shift register (a nilpotent Jordan block, eigenvalues hopelessly ill-conditioned) into a coupled 2-state
    plant: the Schur-form response, batched and at one point, equals a dense solve to 1e-12.
    """
    A, B, C, D = _lag_delay(2.0, 0.9, 20)
    n = A.shape[0]
    A = block_diag(A, [[0.5, 0.3], [-0.3, 0.5]])
    A[n, 0] = 0.7  # the lag drives the extra pair, which feeds back into the lag
    A[0, n + 1] = 0.2
    B = np.vstack([B, rng.normal(size=(2, 1))])
    C = np.hstack([C, rng.normal(size=(1, 2))])
    z = np.exp(1j * np.linspace(0.0, math.pi, 101))
    ref = np.stack([C @ np.linalg.solve(zk * np.eye(A.shape[0]) - A, B) + D for zk in z])
    G = margins._Response(A, B, C, D)
    scale = np.abs(ref).max()
    assert np.abs(G(z) - ref).max() <= 1e-12 * scale
    assert max(np.abs(G.matrix(zk) - r).max() for zk, r in zip(z, ref, strict=True)) <= 1e-12 * scale


@pytest.mark.parametrize("m", [2, 3])
def test_mu_bounds_meet_for_up_to_three_blocks(m, rng):
    """The mu bounds meet for up to three blocks.

    For m <= 3 complex scalar blocks mu equals its D-scaling bound: Newton's method on log D closes the gap to 1e-10
    on random matrices, no higher than a Nelder-Mead polish from there.
    """
    M = rng.normal(size=(20, m, m)) + 1j * rng.normal(size=(20, m, m))
    ub, x, lb = margins._refine(M, np.log(margins._osborne(M)[:, 1:]))
    assert np.all(lb <= ub * (1.0 + 1e-12))
    assert np.all(ub <= lb * (1.0 + 1e-10))
    for k in range(5):
        assert ub[k] <= margins._mu_upper(M[k], x[k])[0] * (1.0 + 1e-10)


def test_mu_bounds_bracket_for_four_blocks(rng):
    """For m = 4 a gap is possible: the refined bounds still bracket (lb <= ub) and improve on Osborne's bound."""
    M = rng.normal(size=(50, 4, 4)) + 1j * rng.normal(size=(50, 4, 4))
    x0 = np.log(margins._osborne(M)[:, 1:])
    ub, _, lb = margins._refine(M, x0)
    assert np.all(lb <= ub * (1.0 + 1e-12))
    assert np.all(ub <= margins._sigma_max(M, x0) * (1.0 + 1e-15))
    assert np.median(ub / lb - 1.0) < 1e-10  # the bounds meet for most


def test_gain_walk_bisects_a_loss_no_candidate_explains():
    """The gain walk bisects a loss of stability that no candidate explains.

    The sampled gains are the safety net under the candidates: stability lost at k = 2 (a crossover the grid missed)
    with a wrong candidate at 3 gives 2, by bisection; a candidate that does not change stability is passed over for the
    one that does.
    """

    def closed(k):
        return np.diag([0.5, 1.5])

    walk = margins._gain_loss
    k, _ = walk(lambda k: not 2.0 < k < 5.0, closed, [(3.0, 1.0)], 0.0, up=True)
    assert k == pytest.approx(2.0, rel=1e-9)
    k, _ = walk(lambda k: not 2.0 < k < 5.0, closed, [], 0.0, up=True)  # no candidate at all: the samples
    assert k == pytest.approx(2.0, rel=1e-9)
    assert walk(lambda k: k < 4.0, closed, [(2.0, 1.0), (4.0, 7.0)], 0.0, up=True) == (4.0, 7.0)
    assert walk(lambda k: k > 0.25, closed, [(0.25, 3.0)], 0.0, up=False) == (0.25, 3.0)
    assert walk(lambda k: True, closed, [(0.5, 1.0)], 0.0, up=False) == (0.0, pytest.approx(math.nan, nan_ok=True))


def test_frequency_grid_clusters_only_where_finer():
    """The frequency grid keeps a root's cluster only where it is finer.

    A lightly damped root keeps its cluster (points within sigma of w0); a well damped one adds no point to the log
    grid, which already resolves it more finely.
    """
    light = margins._frequency_grid(np.array([-1e-4 + 10j, -1e-4 - 10j]), 0.0, 200)
    assert np.abs(light - 10.0).min() < 1e-4
    assert np.count_nonzero(np.abs(light - 10.0) < 1e-3) >= 20
    damped = margins._frequency_grid(np.array([-20 + 10j, -20 - 10j]), 0.0, 200)
    lo, hi = margins._grid_span(np.array([-20 + 10j]), 0.0)
    assert damped.size == 199  # the log grid less its top end
    assert damped[0] == pytest.approx(lo) and damped[-1] < hi


# --------------------------------------------------------------------------------------------------
# first_instability
# --------------------------------------------------------------------------------------------------


def _delayed_integrator_radius(tau, k=1.0, Ts=0.01):
    """Spectral radius of a sampled integrator loop with an extra delay.

    Spectral radius of x' = u(t - tau), u[n] = -k x[n] behind a zero-order hold, re-discretised exactly for the delay
    tau = d Ts + eps: x[n+1] = x[n] + (Ts - eps) u[n-d] + eps u[n-d-1]; state (x, u[n-1], ..., u[n-d-1]).
    """
    d = math.floor(tau / Ts + 1e-12)
    eps = tau - d * Ts
    N = d + 2

    def u_row(j):
        r = np.zeros(N)
        if j == 0:
            r[0] = -k
        else:
            r[j] = 1.0
        return r

    Phi = np.zeros((N, N))
    Phi[0] = np.eye(N)[0] + (Ts - eps) * u_row(d) + eps * u_row(d + 1)
    Phi[1] = u_row(0)
    for j in range(2, N):
        Phi[j, j - 1] = 1.0
    return float(np.abs(np.linalg.eigvals(Phi)).max())


@pytest.mark.parametrize("Ts", [0.02, 0.05])
def test_delay_margin_of_a_sampled_integrator(Ts):
    """A sampled integrator's delay margin is exact in whole samples.

    The integer-delay margin is exact (test_sampled_integrator_with_delay's GM with K = k Ts: unstable from the first d
    with 2 sin(pi / (4 d + 2)) <= k Ts), so the first unstable delay lies in ((d - 1) Ts, d Ts]; and it is the
    continuous loop's pi / (2 k) less the hold's half sample, to O(Ts^2) (observed < 0.002 Ts).
    """
    k = 1.0
    tau = first_instability(lambda t: _delayed_integrator_radius(t, k, Ts), 0.0, 3.0, 0.1, 1e-7)
    d = next(d for d in range(1, 10000) if 2.0 * math.sin(math.pi / (4 * d + 2)) <= k * Ts)
    assert (d - 1) * Ts < tau <= d * Ts
    assert tau == pytest.approx(math.pi / (2.0 * k) - Ts / 2.0, abs=0.02 * Ts)
    assert _delayed_integrator_radius(tau, k, Ts) >= 1.0 > _delayed_integrator_radius(tau - 2e-7, k, Ts)


def test_first_instability_scan_and_bisect():
    assert first_instability(lambda x: math.exp(x - 1.2345), 0.0, 5.0, 0.1, 1e-10) == pytest.approx(1.2345, abs=1e-10)
    assert first_instability(lambda x: 0.5, 0.0, 5.0, 0.1, 1e-6) == math.inf
    assert first_instability(lambda x: 2.0, 1.0, 5.0, 0.1, 1e-6) == 1.0  # unstable at the start
    assert first_instability(lambda x: 0.5 if x < 4.97 else 1.0, 0.0, 5.0, 1.0, 1e-9) == pytest.approx(4.97)
    assert first_instability(lambda x: math.nan if x > 2.0 else 0.0, 0.0, 5.0, 0.5, 1e-9) == pytest.approx(2.0)


# --------------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------------

_A, _B, _C, _D = np.array([[-1.0]]), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))


@pytest.mark.parametrize("func", [loop_at_a_time, disk_margin])
@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((np.ones((2, 3)), _B, _C, _D, 0.0), "A"),
        ((_A, np.ones((2, 1)), _C, _D, 0.0), "B"),
        ((_A, _B, np.ones((1, 2)), _D, 0.0), "C"),
        ((np.eye(2) * -1, np.ones((2, 2)), np.ones((1, 2)), np.zeros((1, 2)), 0.0), "C"),  # L is 1x2: not square
        ((_A, _B, _C, np.zeros((2, 2)), 0.0), "D"),
        ((np.array([[math.nan]]), _B, _C, _D, 0.0), "A"),
        ((_A, _B, _C, np.array([[math.inf]]), 0.0), "D"),
        ((_A, np.array([1.0]), _C, _D, 0.0), "B"),
        ((_A, _B, _C, _D, -0.1), "Ts"),
        ((_A, _B, _C, _D, math.nan), "Ts"),
        ((np.array([[1.0]]), _B, _C, _D, 0.0), "closed loop"),  # s = 0: 1 - 1 = 0, not Hurwitz
    ],
)
def test_bad_input_names_the_argument(func, args, name):
    with pytest.raises(ValueError, match=name):
        func(*args)


def test_bad_omega_and_first_instability_arguments():
    with pytest.raises(ValueError, match="omega"):
        disk_margin(0.5 * _A, 0.1 * _B, _C, _D, 0.1, omega=[0.0, 40.0])  # above pi/Ts (z = 0.4: stable)
    with pytest.raises(ValueError, match="omega"):
        disk_margin(_A, _B, _C, _D, 0.0, omega=[1.0, math.nan])
    for kwargs, name in (({"step": 0.0}, "step"), ({"tol": -1.0}, "tol"), ({"stop": -1.0}, "stop")):
        args = {"start": 0.0, "stop": 1.0, "step": 0.1, "tol": 1e-6} | kwargs
        with pytest.raises(ValueError, match=name):
            first_instability(lambda x: 0.0, **args)
    for kwargs, message in (
        ({"start": math.inf}, "start: expected a finite number, got inf"),
        ({"stop": "1"}, "stop: expected a finite number, got '1'"),
        ({"step": math.nan}, "step: expected a finite number, got nan"),
        ({"tol": None}, "tol: expected a finite number, got None"),
    ):
        args = {"start": 0.0, "stop": 1.0, "step": 0.1, "tol": 1e-6} | kwargs
        with pytest.raises(ValueError, match=f"^{message}$"):
            first_instability(lambda x: 0.0, **args)
    for kwargs, message in (
        ({"tol": 0.0}, "tol: must be > 0, got 0.0"),
        ({"step": -0.1}, "step: must be > 0, got -0.1"),
        ({"stop": -1.0}, r"stop: must be >= start \(-1.0 < 0.0\)"),
    ):
        args = {"start": 0.0, "stop": 1.0, "step": 0.1, "tol": 1e-6} | kwargs
        with pytest.raises(ValueError, match=f"^{message}$"):
            first_instability(lambda x: 0.0, **args)
    with pytest.raises(ValueError, match=r"^radius: expected a callable radius\(x\) -> float$"):
        first_instability(0.5, 0.0, 1.0, 0.1, 1e-6)


def test_first_instability_finds_the_first_window_and_a_negative_start():
    """The scan finds an instability window wider than its step, and scans from a negative start to the stop."""
    window = first_instability(lambda x: 2.0 if 1.2345 <= x <= 1.5 else 0.5, 0.0, 5.0, 0.1, 1e-10)
    assert window == pytest.approx(1.2345, abs=1e-10)
    assert first_instability(lambda x: math.exp(x - 1.2345), -1.0, 3.0, 0.5, 1e-10) == pytest.approx(1.2345, abs=1e-10)
    assert first_instability(lambda x: 0.5 if x < 2.0 else 1.0, 2.0, 2.0, 0.1, 1e-6) == 2.0  # a one-point range
    assert first_instability(lambda x: 0.5, 2.0, 2.0, 0.1, 1e-6) == math.inf


def _brute_mu(M: np.ndarray) -> float:
    """Mu of M (complex diagonal structure, m <= 3 blocks): ``max rho(Q M)`` over the phases of Q by brute force.

    A grid over the phases then a tight Nelder-Mead polish from its best point.  For m <= 3 blocks mu equals its
    D-scaling upper bound, so this referees both bounds.
    """
    m = M.shape[0]

    def rho(th: np.ndarray) -> float:
        return float(np.abs(np.linalg.eigvals(np.exp(1j * np.r_[0.0, th])[:, None] * M)).max())

    g = np.linspace(-math.pi, math.pi, 721 if m == 2 else 61)
    best = max(itertools.product(g, repeat=m - 1), key=lambda t: rho(np.array(t)))
    res = minimize(lambda t: -rho(t), np.array(best), method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-15})
    return max(-float(res.fun), rho(np.array(best)))


@pytest.mark.parametrize("m", [2, 3])
def test_mu_upper_polish_reaches_mu_from_a_poor_start(m, rng):
    """Nelder-Mead on log D from a poor start reaches mu (m <= 3) to 1e-9, at the scaling it returns."""
    M = rng.normal(size=(m, m)) + 1j * rng.normal(size=(m, m))
    x0 = np.full(m - 1, 2.0)
    ub, x = margins._mu_upper(M, x0)
    assert ub == pytest.approx(_brute_mu(M), rel=1e-9)
    assert ub == pytest.approx(np.linalg.norm(margins._scaled(M[None], x[None])[0], 2), rel=1e-12)
    assert ub < 0.5 * margins._sigma_max(M[None], x0[None])[0]  # the start was poor
    ub1, x1 = margins._mu_upper(M[:1, :1], np.zeros(0))  # one block: |M| by rounding, no search
    assert ub1 == pytest.approx(abs(M[0, 0]), rel=1e-14) and x1.shape == (0,)


@pytest.mark.parametrize("m", [2, 3])
def test_mu_lower_local_search_climbs_to_mu(m, rng):
    """From phases 0.3 rad off the aligned ones at the optimal D, the local search climbs back to mu (m <= 3)."""
    M = rng.normal(size=(m, m)) + 1j * rng.normal(size=(m, m))
    _, x = margins._mu_upper(M, np.zeros(m - 1))
    q = margins._aligned_phases(M[None], np.exp(np.r_[0.0, x])[None])[0] * np.exp(0.3j * np.arange(m))
    start = float(np.abs(np.linalg.eigvals(q[:, None] * M)).max())
    mu = _brute_mu(M)
    assert start < mu * (1.0 - 1e-4)  # the start is off
    assert margins._mu_lower(M, q) == pytest.approx(mu, rel=1e-8)
    assert margins._mu_lower(M[:1, :1], q[:1]) == pytest.approx(abs(M[0, 0]), rel=1e-14)


def test_boundary_frequency_is_that_of_the_eigenvalue_closest_to_instability():
    """The boundary frequency is that of the eigenvalue closest to instability.

    Discrete: the angle over Ts of the largest |z| (not of the largest real part); continuous: |Im| of the
    largest real part (not of the largest |s|).
    """
    rot = 0.99 * np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    assert margins._boundary_frequency(block_diag(0.98, rot, -0.3), 0.05) == pytest.approx(0.7 / 0.05, rel=1e-12)
    assert margins._boundary_frequency(block_diag(-0.995, rot), 2.0) == pytest.approx(math.pi / 2.0, rel=1e-12)
    pair = np.array([[-0.1, 3.0], [-3.0, -0.1]])
    assert margins._boundary_frequency(block_diag(-0.05, pair), 0.0) == 0.0
    assert margins._boundary_frequency(block_diag(-2.0, pair, [[-0.5, 40.0], [-40.0, -0.5]]), 0.0) == pytest.approx(3.0)


@pytest.mark.parametrize("m", [2, 3])
def test_mu_bounds_meet_below_one_and_at_a_single_point(m, rng):
    """The bounds meet for mu < 1 too (log sigma < 0), on one matrix as on a stack, at brute force's mu."""
    M = 0.1 * (rng.normal(size=(6, m, m)) + 1j * rng.normal(size=(6, m, m)))
    for stack in (M[:1], M):
        ub, _, lb = margins._refine(stack, np.log(margins._osborne(stack)[:, 1:]))
        assert np.all(ub < 1.0) and np.all(ub <= lb * (1.0 + 1e-10)) and np.all(lb <= ub * (1.0 + 1e-12))
        assert ub[0] == pytest.approx(_brute_mu(M[0]), rel=1e-9)
    ub, x, lb = margins._refine(M[:0], np.zeros((0, m - 1)))
    assert ub.shape == lb.shape == (0,) and x.shape == (0, m - 1)


def test_mu_bounds_of_a_diagonal_matrix_are_its_largest_entry():
    """``mu(diag(d)) = max |d_i|``, both bounds.

    The top singular vectors are unit vectors, so the aligned phases of the other channels are undefined (0 / 0)
    and must stay unit-modulus for rho(Q M) to be a lower bound.
    """
    M = np.diag([3.0, 2.0 + 1.5j, -1.0])[None]
    ub, _, lb = margins._refine(M, np.zeros((1, 2)))
    assert ub[0] == pytest.approx(3.0, rel=1e-12) and lb[0] == pytest.approx(3.0, rel=1e-12)
    assert margins._aligned_lower(M, np.zeros((1, 2)))[0] == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_log_sigma_derivatives_are_finite_differences(m, rng):
    """Gradient and Hessian of ``log sigma_max(D M D^-1)`` in log D against central differences.

    h = 1e-4: truncation ~h^2, rounding ~eps / h^2 for the Hessian, both near 1e-8.
    """
    M = rng.normal(size=(1, m, m)) + 1j * rng.normal(size=(1, m, m))
    x = 0.3 * rng.normal(size=(1, m - 1))

    def f(y: np.ndarray) -> float:
        return math.log(np.linalg.norm(margins._scaled(M, y[None])[0], 2))

    U, s, Vh = np.linalg.svd(margins._scaled(M, x))
    g, H = margins._log_sigma_derivatives(U, s, Vh)
    h, E = 1e-4, np.eye(m - 1)
    g_ref = np.array([(f(x[0] + h * e) - f(x[0] - h * e)) / (2 * h) for e in E])
    H_ref = np.array(
        [
            [
                (f(x[0] + h * a + h * b) - f(x[0] + h * a - h * b) - f(x[0] - h * a + h * b) + f(x[0] - h * a - h * b))
                / (4 * h * h)
                for b in E
            ]
            for a in E
        ]
    )
    np.testing.assert_allclose(g[0], g_ref, atol=1e-7)
    np.testing.assert_allclose(H[0], H_ref, atol=1e-6)
    np.testing.assert_array_equal(H[0], H[0].T)


def _schur_complement(Lm: np.ndarray, i: int) -> complex:
    """``L_ii - L_ir (I + L_rr)^-1 L_ri`` of one MIMO response, by numpy's dense solve."""
    r = [j for j in range(Lm.shape[0]) if j != i]
    return complex(Lm[i, i] - Lm[i, r] @ np.linalg.solve(np.eye(len(r)) + Lm[np.ix_(r, r)], Lm[r, i]))


def test_channel_realisation_is_the_loop_with_the_others_closed():
    """``(A_i, b_i, c_i, d_i)`` of channel i has the Schur complement of the MIMO response as its response."""
    z = np.exp(1j * np.array([0.1, 0.7, 2.0]))
    for i in range(2):
        Ai, bi, ci, di = margins._channel(A2, B2, C2, D2, i)
        for zk in z:
            Lm = C2 @ np.linalg.solve(zk * np.eye(4) - A2, B2) + D2
            got = (ci @ np.linalg.solve(zk * np.eye(4) - Ai, bi))[0, 0] + di
            assert got == pytest.approx(_schur_complement(Lm, i), rel=1e-12)


def test_siso_zeros_are_the_numerators_roots():
    """Zeros of ``c (zI - A)^-1 b + d`` against the roots of scipy's transfer-function numerator."""
    from scipy.signal import ss2tf

    A = np.array([[0.9, 0.2, 0.0], [-0.1, 0.5, 0.3], [0.0, 0.4, -0.3]])
    b, c = np.array([[1.0], [0.5], [-0.2]]), np.array([[0.3, -1.0, 2.0]])
    for d in (0.0, 0.7):
        num, _ = ss2tf(A, b, c, np.array([[d]]))
        ref = np.roots(np.trim_zeros(num[0], "f"))
        got = margins._siso_zeros(A, b, c, d)
        assert got.size == ref.size == (3 if d else 2)
        assert max(np.abs(ref - g).min() for g in got) < 1e-10  # the same roots, in any order
        assert max(np.abs(got - r).min() for r in ref) < 1e-10


def test_channel_ratios_survive_a_singular_point():
    """A point where ``I + L_rr`` is singular (a pole of L_i) is NaN for that channel alone.

    Every other point and channel is still the Schur complement (the batch falls back to point-by-point solves).
    """
    rng = np.random.default_rng(3)
    Lz = rng.normal(size=(5, 3, 3)) + 1j * rng.normal(size=(5, 3, 3))
    Lz[2, 1:, 1:] = [[-1.0, 0.0], [0.0, 0.5]]  # I + L_rr of channel 0 singular at point 2
    out = margins._channel_ratios(Lz)
    assert np.isnan(out[2, 0])
    for k, i in itertools.product(range(5), range(3)):
        if (k, i) != (2, 0):
            assert out[k, i] == pytest.approx(_schur_complement(Lz[k], i), rel=1e-12)


def _rotation(k: float) -> np.ndarray:
    """A closed loop whose boundary eigenvalues ``(k / 2) e^{+-0.7j}`` cross the unit circle at k = 2."""
    return 0.5 * k * np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])


def test_gain_walk_reports_the_frequency_of_a_bisected_loss():
    """A bisected loss reports the crossing eigenvalue's frequency at the unstable end (0.7 / Ts).

    A pole through infinity (the closed loop not computable there) reports inf.
    """
    walk = margins._gain_loss

    def stable(k: float) -> bool:
        return margins._is_stable(_rotation(k), 0.1)

    k, w = walk(stable, _rotation, [(1.5, 3.0)], 0.1, up=True)  # a candidate that changes nothing: passed over
    assert k == pytest.approx(2.0, rel=1e-9) and w == pytest.approx(7.0, rel=1e-12)

    def ill_posed(k: float) -> np.ndarray:
        raise np.linalg.LinAlgError("singular")

    k, w = walk(lambda k: k < 1.5, ill_posed, [], 0.0, up=True)
    assert k == pytest.approx(1.5, rel=1e-9) and w == math.inf


def test_gain_walk_samples_every_half_decade_for_six_decades():
    """The samples are 10^(j/2), j = 1..12, each way.

    A loss window around one sample is found, one between samples or past 10^6 is not (no candidate points
    there); a loss between two samples is bisected.
    """
    walk, closed = margins._gain_loss, _rotation
    for centre, up in ((10**0.5, True), (10**-0.5, False), (10**3.5, True), (10**-5.5, False)):
        k, _ = walk(lambda k, c=centre: not c / 1.003 < k < c * 1.003, closed, [], 0.0, up=up)
        assert k == pytest.approx(centre * (1.003 if not up else 1 / 1.003), rel=1e-9)
    for centre, up in ((10**0.75, True), (10**-0.75, False)):
        assert walk(lambda k, c=centre: not c / 1.003 < k < c * 1.003, closed, [], 0.0, up=up)[0] == (
            math.inf if up else 0.0
        )
    assert walk(lambda k: k < 2e6, closed, [], 0.0, up=True)[0] == math.inf
    assert walk(lambda k: k > 0.5e-6, closed, [], 0.0, up=False)[0] == 0.0
    k, _ = walk(lambda k: k < 5.0, closed, [], 0.0, up=True)  # between the samples 3.16 and 10
    assert k == pytest.approx(5.0, rel=1e-9)
    k, _ = walk(lambda k: k < 1.5, closed, [], 0.0, up=True)  # between k = 1 and the first sample
    assert k == pytest.approx(1.5, rel=1e-9)


def test_gain_walk_keeps_its_samples_beside_candidates():
    """Candidates that explain nothing leave the samples in the walk.

    An unexplained loss just past k = 1 is bisected from k = 1, not taken as the nearest candidate's.
    """
    walk, closed = margins._gain_loss, _rotation
    k, _ = walk(lambda k: not 2.0 < k < 5.0, closed, [(1.5, 1.0), (20.0, 2.0)], 0.0, up=True)
    assert k == pytest.approx(2.0, rel=1e-9)
    k, _ = walk(lambda k: k < 1.1, closed, [(5.0, 1.0), (1.2, 9.0)], 0.0, up=True)
    assert k == pytest.approx(1.1, rel=1e-9)
    assert walk(lambda k: k < 1.5, closed, [(1.5, 9.0)], 0.0, up=True) == (1.5, 9.0)  # below 2: still a candidate


def test_crossing_locates_a_root_to_rounding_at_any_scale():
    """brentq to rounding relative to the bracket: a root at 1.2345678e-6 to 1e-14 relative.

    Without a sign change, the end where |f| is smaller.
    """
    r = 1.2345678e-6
    # a curved f (brentq's secant steps would land on a straight line's root at once)
    assert margins._crossing(lambda x: math.log(x / r), 1e-6, 2e-6) == pytest.approx(r, rel=1e-14)
    assert margins._crossing(lambda x: x, 1.0, 2.0) == 1.0
    assert margins._crossing(lambda x: 3.0 - x, 1.0, 2.0) == 2.0


@pytest.mark.parametrize(("K", "Ts"), [(1.0, 1.0), (0.5, 0.1)])
def test_integrator_gain_margin_is_the_nyquist_candidate_exactly(K, Ts):
    """``x+ = x + K u``, ``u = -x``: the pole 1 - k K reaches -1 at k = 2 / K, at the Nyquist frequency.

    L is real there: the candidate gives the margin to rounding (bisection on the eigenvalues: only 1e-10).
    """
    r = loop_at_a_time([[1.0]], [[K]], [[1.0]], [[0.0]], Ts)[0]
    assert 10 ** (r["gain_margin_up_db"] / 20) == pytest.approx(2.0 / K, rel=1e-13)
    assert r["gain_margin_up_rad_s"] == pytest.approx(math.pi / Ts, rel=1e-15)


def test_lag_gain_down_margin_is_the_dc_candidate_exactly():
    """``L = 2 / (s - 1)``: the pole 1 - 2k leaves the left half plane below k = 1/2, at w = 0 where L = -2."""
    r = loop_at_a_time([[1.0]], [[2.0]], [[1.0]], [[0.0]], 0.0)[0]
    assert 10 ** (r["gain_margin_down_db"] / 20) == pytest.approx(0.5, rel=1e-13)
    assert r["gain_margin_down_rad_s"] == 0.0


def test_narrow_gain_crossover_band_is_found():
    """``L = 21 s / (s + 10)^2`` exceeds 1 only between ``w = (21 -+ sqrt(41)) / 2``, a quarter decade.

    The phase there is ``+-(90 - 2 atan(w / 10))``: PM = 180 - that; no phase crossover with Re L < 0 (no gain
    margin).
    """
    A, B, C, D = _ss_siso([21.0, 0.0], np.poly([-10.0, -10.0]))
    r = loop_at_a_time(A, B, C, D, 0.0)[0]
    w_c = np.array([(21 - math.sqrt(41)) / 2, (21 + math.sqrt(41)) / 2])
    pm = 180.0 - abs(90.0 - math.degrees(2 * math.atan(w_c[0] / 10)))
    assert r["phase_margin_deg"] == pytest.approx(pm, rel=1e-9)
    assert np.abs(w_c - r["crossover_rad_s"]).min() < 1e-9 * w_c[1]
    assert (r["gain_margin_up_db"], r["gain_margin_down_db"]) == (math.inf, -math.inf)


def test_unstable_nominal_loop_message():
    with pytest.raises(ValueError, match=r"^A, B, C, D: the nominal closed loop A - B \(I \+ D\)\^-1 C is not stable$"):
        loop_at_a_time([[1.0]], [[-1.0]], [[1.0]], [[0.0]], 0.0)


def test_pole_through_infinity_is_the_feedthrough_candidate_exactly():
    """``L = 1 / (s + 1) - 1/2``: the closed-loop pole ``-(1 + k/2) / (1 - k/2)`` passes through infinity at k = 2."""
    r = loop_at_a_time([[-1.0]], [[1.0]], [[1.0]], [[-0.5]], 0.0)[0]
    assert 10 ** (r["gain_margin_up_db"] / 20) == pytest.approx(2.0, rel=1e-13)
    assert r["gain_margin_up_rad_s"] == math.inf and r["gain_margin_down_db"] == -math.inf


def test_phase_crossover_gain_margin_is_exact():
    """``L = 1 / (s (s + 1)^2)`` is -1/2 at w = 1: the margin is 2, to rounding (brentq on Im L, then -1 / Re L)."""
    A, B, C, D = _ss_siso([1.0], np.poly([0.0, -1.0, -1.0]))
    r = loop_at_a_time(A, B, C, D, 0.0)[0]
    assert 10 ** (r["gain_margin_up_db"] / 20) == pytest.approx(2.0, rel=1e-12)
    assert r["gain_margin_up_rad_s"] == pytest.approx(1.0, rel=1e-12)


def test_phase_margin_is_the_smallest_over_the_crossovers():
    """The phase margin is the smallest over the gain crossovers.

    ``L = 21 s / ((s + 10)^2 (s / 100 + 1)^2)`` crosses |L| = 1 twice; the lag makes the upper crossover's margin
    the smaller one.  Referee: brentq on the closed-form |L(jw)| either side of its peak.
    """
    A, B, C, D = _ss_siso([21.0, 0.0], np.polymul(np.poly([-10.0, -10.0]), [1e-4, 2e-2, 1.0]))
    r = loop_at_a_time(A, B, C, D, 0.0)[0]

    def L(w: float) -> complex:
        s = 1j * w
        return 21 * s / ((s + 10) ** 2 * (s / 100 + 1) ** 2)

    w_c = [brentq(lambda w: abs(L(w)) - 1.0, lo, hi, xtol=1e-14) for lo, hi in ((1.0, 10.0), (10.0, 100.0))]
    pm = [180.0 - abs(math.degrees(np.angle(L(w)))) for w in w_c]
    assert pm[1] < pm[0] - 10.0
    assert r["phase_margin_deg"] == pytest.approx(pm[1], rel=1e-9)
    assert r["crossover_rad_s"] == pytest.approx(w_c[1], rel=1e-9)


def test_disk_margin_argument_messages():
    for args, message in (
        ((_A, _B, _C, -np.eye(1), 0.0), r"D: I \+ D is singular \(an ill-posed loop\)"),
        ((_A, -2 * _B, _C, _D, 0.0), r"A, B, C, D: the nominal closed loop A - B \(I \+ D\)\^-1 C is not stable"),
    ):
        with pytest.raises(ValueError, match=f"^{message}$"):
            disk_margin(*args)
    for omega, message in (
        ([], r"omega: expected a non-empty array of frequencies >= 0 \(rad/s\), no NaN"),
        ([1.0, -1.0], r"omega: expected a non-empty array of frequencies >= 0 \(rad/s\), no NaN"),
        (["x"], r"omega: expected an array of frequencies \(.*\)"),
    ):
        with pytest.raises(ValueError, match=f"^{message}$"):
            disk_margin(_A, _B, _C, _D, 0.0, omega=omega)


def test_disk_margin_on_given_frequencies():
    """``L = K / (z - 1)``, K = 1/2: ``|S - 1/2|`` peaks at z = -1, ``|-2 / (K - 2) - 1/2| = 5/6`` (alpha 6/5).

    A given grid may hold 0, a single point, and pi/Ts itself or rounding above it (taken as pi/Ts); the peak
    found on it is at its largest frequency, below pi/Ts on a grid that stops short.
    """
    args = (np.eye(1), 0.5 * np.eye(1), np.eye(1), np.zeros((1, 1)), 0.1)
    top = math.pi / 0.1
    for omega in ([0.0, 1.0, top], [top * (1 + 1e-13)], [0.0, top]):
        dm = disk_margin(*args, omega=omega)
        assert dm["alpha"] == pytest.approx(1.2, rel=1e-12) and dm["omega_rad_s"] == top
    dm = disk_margin(*args, omega=[0.0, 15.0])
    assert dm["omega_rad_s"] == 15.0 and dm["alpha"] > 1.2 * (1 + 1e-3)
    S = 1.0 / (1.0 + 0.5 / (np.exp(1.5j) - 1.0))
    assert dm["alpha"] == pytest.approx(1.0 / abs(S - 0.5), rel=1e-12)


def test_disk_margin_peak_at_dc_and_with_feedthrough():
    """``L = -1/2 / (s + 1)``: S = (s + 1) / (s + 1/2) peaks at w = 0, |2 - 1/2| = 3/2 (alpha 2/3).

    A static ``L = -0.3``: S = 1 / 0.7 everywhere (alpha = 1 / |1/0.7 - 1/2|).
    """
    dm = disk_margin(_A, -0.5 * _B, _C, _D, 0.0)
    assert dm["alpha"] == pytest.approx(2.0 / 3.0, rel=1e-12) and dm["omega_rad_s"] == 0.0
    dm = disk_margin(_A, 0.0 * _B, _C, -0.3 * np.eye(1), 0.0)
    assert dm["alpha"] == pytest.approx(1.0 / abs(1.0 / 0.7 - 0.5), rel=1e-12)


def test_disk_margin_bounds_meet_for_three_channels_and_a_large_margin():
    """For three channels mu equals its D-scaling bound: alpha and alpha_upper meet, to 1e-9.

    On a coupled 3x3 loop, also when the feedback is weak (alpha > 1, mu < 1); python-control agrees.
    """
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    pytest.importorskip("slycot", reason="python-control needs slycot (AB13MD) for MIMO disk margins")
    rng = np.random.default_rng(7)
    A = np.diag([-1.0, -2.0, -3.0, -0.5, -4.0]) + 0.3 * rng.normal(size=(5, 5))
    B, C = rng.normal(size=(5, 3)), rng.normal(size=(3, 5))
    D = 0.1 * rng.normal(size=(3, 3))
    for g in (1.0, 0.2):
        dm = disk_margin(A, g * B, C, g * D, 0.0)
        assert dm["alpha_upper"] <= dm["alpha"] * (1.0 + 1e-9)
        ref, _, _ = control.disk_margins(control.ss(A, g * B, C, g * D), _referee_omega(dm, 0.0))
        assert dm["alpha"] == pytest.approx(ref, rel=1e-6)
    assert dm["alpha"] > 1.0


def test_sensitivity_realisation_is_the_inverse_return_difference():
    rng = np.random.default_rng(5)
    A, B, C, D = (
        -np.eye(4) + 0.2 * rng.normal(size=(4, 4)),
        rng.normal(size=(4, 2)),
        rng.normal(size=(2, 4)),
        0.3 * rng.normal(size=(2, 2)),
    )
    As, Bs, Cs, Ds = margins._sensitivity(A, B, C, D)
    for s in (0.3j, 2.0 + 1.0j):
        L = C @ np.linalg.solve(s * np.eye(4) - A, B) + D
        S = Cs @ np.linalg.solve(s * np.eye(4) - As, Bs) + Ds
        np.testing.assert_allclose(S, np.linalg.inv(np.eye(2) + L), rtol=1e-12, atol=1e-12)


def test_disk_gain_margin_is_infinite_from_alpha_two():
    assert margins.disk_gain_margin_db(2.0) == math.inf and margins.disk_gain_margin_db(2.5) == math.inf
    assert margins.disk_gain_margin_db(1.0) == pytest.approx(20 * math.log10(3.0), rel=1e-15)


def test_argument_messages_name_the_argument_exactly():
    ok = (_A, _B, _C, _D, 0.0)
    for k, bad, message in (
        (0, [[1.0], [1.0, 2.0]], r"A: not an array \(.*\)"),
        (1, [[1j]], "B: expected a real numeric array, got dtype complex128"),
        (1, [["x"]], "B: expected a real numeric array, got dtype <U1"),
        (0, [[math.nan]], "A: contains NaN or inf"),
        (1, [[math.inf]], "B: contains NaN or inf"),
        (2, [[math.nan]], "C: contains NaN or inf"),
        (3, [[math.inf]], "D: contains NaN or inf"),
        (2, [[1.0], [1.0]], "C: L must be square: C has 2 outputs but B has 1 inputs"),
        (4, "abc", "Ts: expected a number, got 'abc'"),
    ):
        args = list(ok)
        args[k] = bad
        with pytest.raises(ValueError, match=f"^{message}$"):
            loop_at_a_time(*args)


def test_stability_test_of_eigenvalues():
    """Strictly inside the unit circle or the left half plane; a non-finite eigenvalue is not stable."""
    stable = margins._stable_eigenvalues
    assert stable(np.array([0.999, -0.5j]), 0.1) and not stable(np.array([0.5, 1.0]), 0.1)
    assert stable(np.array([-1e-9, -3.0]), 0.0) and not stable(np.array([-1.0, 0.0]), 0.0)
    assert not stable(np.array([math.nan, 0.1]), 0.1) and not stable(np.array([-1.0, -math.inf]), 0.0)


def test_continuous_equivalents_of_discrete_poles():
    """``log(z) / Ts``, with z = 0 (a delay line's pole) dropped; continuous poles unchanged."""
    np.testing.assert_allclose(margins._to_s(np.array([0.5, 0.0, -0.25]), 1.0), np.log([0.5, -0.25 + 0j]))
    np.testing.assert_allclose(margins._to_s(np.array([0.5, 0.0]), 0.1), [math.log(0.5) / 0.1])
    assert margins._to_s(np.array([0.0, -2.0]), 0.0).tolist() == [0.0, -2.0]


def test_grid_span_is_three_decades_past_the_roots_within_its_clamps():
    """The grid spans three decades past the roots: ``w_lo = 1e-3 min |s|``, ``w_hi = 1e3 max(1, max |s|)``.

    Discrete: ``w_hi = pi/Ts``.  Roots up to 1e-9 do not count; ``w_lo`` is clamped to ``[1e-9 w_hi, 1e-3 w_hi]``
    and is 1e-3 without roots.
    """
    span = margins._grid_span
    assert span(np.array([-0.5, -2 + 3j, -1e-10, math.inf]), 0.0) == pytest.approx((5e-4, 1e3 * math.sqrt(13)))
    assert span(np.array([-0.2]), 0.0) == pytest.approx((2e-4, 1e3))
    assert span(np.zeros(0), 0.0) == pytest.approx((1e-3, 1e3))
    assert span(np.array([2e-9]), 0.0) == pytest.approx((1e-6, 1e3))  # 2e-12, clamped up to 1e-9 w_hi
    assert span(np.array([10.0]), 1.0) == pytest.approx((1e-3 * math.pi, math.pi))  # 1e-2, clamped down


def test_frequency_grid_on_a_given_span_and_real_roots():
    """A given span is used as given; real roots add no cluster (the log grid alone, less its top end)."""
    w = margins._frequency_grid(np.array([-3.0, -0.01]), 0.0, 101, (0.1, 10.0))
    np.testing.assert_allclose(w, np.logspace(-1.0, 1.0, 101)[:-1], rtol=1e-14)


def test_osborne_balances_the_off_diagonal_norms():
    """Osborne's scalings equalise each channel's off-diagonal row and column norms of ``|D M D^-1|``.

    For 2x2 in closed form, ``d_2 / d_1 = sqrt(|m_12| / |m_21|)``; for 4x4 the balance holds to the sweeps'
    relative tolerance 1e-6 (squared norms: 4e-6); ``d_0 = 1``.
    """
    rng = np.random.default_rng(9)
    M = rng.normal(size=(3, 2, 2)) + 1j * rng.normal(size=(3, 2, 2))
    d = margins._osborne(M)
    np.testing.assert_allclose(d[:, 0], 1.0, rtol=0, atol=0)
    np.testing.assert_allclose(d[:, 1], np.sqrt(np.abs(M[:, 0, 1]) / np.abs(M[:, 1, 0])), rtol=1e-6)
    M = rng.normal(size=(3, 4, 4)) + 1j * rng.normal(size=(3, 4, 4))
    d = margins._osborne(M)
    P = np.abs(M * d[:, :, None] / d[:, None, :]) ** 2
    P[:, np.arange(4), np.arange(4)] = 0.0
    assert d[:, 0].tolist() == [1.0, 1.0, 1.0]
    np.testing.assert_allclose(P.sum(axis=2), P.sum(axis=1), rtol=4e-6)


def test_disk_margin_of_the_2x2_loop_meets_python_control():
    """Two channels: the refined bounds meet (mu equals the D-scaling bound) and python-control agrees."""
    control = pytest.importorskip("control", minversion="0.10.2", reason="python-control >= 0.10.2 is the referee")
    pytest.importorskip("slycot", reason="python-control needs slycot (AB13MD) for MIMO disk margins")
    dm = disk_margin(A2, B2, C2, D2, TS2)
    assert dm["alpha_upper"] <= dm["alpha"] * (1.0 + 1e-9)
    ref, _, _ = control.disk_margins(control.ss(A2, B2, C2, D2, TS2), _referee_omega(dm, TS2))
    assert dm["alpha"] == pytest.approx(ref, rel=1e-6)
