"""Dryden turbulence (MIL-F-8785C low altitude): scales, spectra, the exact discretisation, seeds, refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm, solve_continuous_lyapunov
from scipy.signal import welch

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.turbulence import FT, W20, DrydenTurbulence, _filter, _van_loan, dryden_psd, low_altitude_scales


def test_low_altitude_scales_meet_the_isotropic_model_at_1000_ft():
    """At 1000 ft the low-altitude formulas give L_u = L_v = L_w = h and sigma_u = sigma_w (0.177 + 0.823 = 1)."""
    s = low_altitude_scales(1000.0 * FT, W20["moderate"])
    np.testing.assert_allclose(s.L, [1000.0 * FT] * 3, rtol=1e-12)
    np.testing.assert_allclose(s.sigma, [0.1 * 30 * 0.514444] * 3, rtol=1e-12)


def test_low_altitude_scales_at_20_ft():
    """At 20 ft: L_w = 20 ft, L_u = 20 / 0.19346^1.2 ft = 143.6 ft, sigma_u / sigma_w = 0.19346^-0.4 = 1.930."""
    s = low_altitude_scales(20.0 * FT, 10.0)
    assert s.L[2] == pytest.approx(20.0 * FT, rel=1e-12)
    assert s.L[0] == s.L[1] == pytest.approx(143.6 * FT, rel=1e-3)
    assert s.sigma[2] == pytest.approx(1.0, rel=1e-12)
    assert s.sigma[0] / s.sigma[2] == pytest.approx(1.930, rel=1e-3)


@pytest.mark.parametrize("longitudinal", [True, False])
@pytest.mark.parametrize("V", [0.5, 5.0, 30.0])
def test_each_filter_has_the_spectrum_and_its_variance_is_sigma_squared(longitudinal, V):
    """|H(j w)|^2 is the Dryden spectrum, which integrates to sigma^2, the filter's stationary output variance."""
    L, sigma = 40.0, 1.7
    A, B, C = _filter(L, sigma, V, longitudinal)
    for w in (0.0, 0.01, 0.3, 4.0, 50.0):
        H = (C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B))[0, 0]
        assert abs(H) ** 2 == pytest.approx(float(dryden_psd(w, L, sigma, V, longitudinal)), rel=1e-12)
    total, _ = quad(lambda w: float(dryden_psd(w, L, sigma, V, longitudinal)), 0.0, np.inf, epsabs=0, epsrel=1e-10)
    assert total == pytest.approx(sigma**2, rel=1e-8)
    gust = DrydenTurbulence(low_altitude_scales(10.0, 5.0), 0)
    P = gust.stationary_covariances(V)  # the model's own three filters, at V floored to 1 m/s
    for j, Pj in enumerate(P):
        _, _, Cj = _filter(gust.scales.L[j], gust.scales.sigma[j], max(V, gust.min_speed), j == 0)
        assert (Cj @ Pj @ Cj.T)[0, 0] == pytest.approx(gust.scales.sigma[j] ** 2, rel=1e-10)


@pytest.mark.parametrize("dt", [1e-3, 0.01, 0.5])
def test_the_discrete_step_keeps_the_stationary_covariance_exactly(dt):
    """P = Phi P Phi^T + Q_d: the sampled gusts have the continuous covariance at any step (no Euler error)."""
    for longitudinal in (True, False):
        A, B, _ = _filter(25.0, 1.0, 3.0, longitudinal)
        P = solve_continuous_lyapunov(A, -math.pi * B @ B.T)
        Phi, Q = _van_loan(A, math.pi * B @ B.T, dt)
        np.testing.assert_allclose(Phi @ P @ Phi.T + Q, P, rtol=1e-10, atol=1e-14 * np.abs(P).max())
        np.testing.assert_allclose(Phi, expm(A * dt), rtol=1e-12, atol=1e-15)


def test_sampled_gusts_have_the_dryden_spectrum():
    """Welch estimates over a band against the spectrum; the tolerance is 5 standard errors of the averages."""
    dt, n, V = 0.05, 2**17, 4.0
    gust = DrydenTurbulence(low_altitude_scales(10.0, W20["moderate"]), seed=7)
    g = np.array([gust.step(V, dt) for _ in range(n)])
    nperseg = 2**11
    f, S = welch(g, fs=1.0 / dt, nperseg=nperseg, axis=0, detrend=False)  # one-sided, per Hz
    w = 2.0 * math.pi * f
    band = (w > 0.2) & (w < 3.0)
    segments = 2 * n // nperseg - 1  # Hann, half overlap
    for j in range(3):
        est = S[band, j] / (2.0 * math.pi)  # per rad/s
        ref = dryden_psd(w[band], gust.scales.L[j], gust.scales.sigma[j], V, j == 0)
        ratio = float(np.mean(est / ref))
        se = 1.0 / math.sqrt(segments * band.sum() / 2.0)  # adjacent Hann bins are correlated: half as many
        assert abs(ratio - 1.0) < 5.0 * se, (j, ratio, se)
    np.testing.assert_allclose(g.std(axis=0), gust.scales.sigma, rtol=0.1)


def test_gusts_are_stationary_from_the_first_step_and_seeded():
    """The first state is drawn from the stationary law (no ramp from zero); a seed gives the same gusts."""
    scales = low_altitude_scales(10.0, W20["light"])
    first = np.array([DrydenTurbulence(scales, seed).step(5.0, 0.01) for seed in range(4000)])
    np.testing.assert_allclose(first.std(axis=0), scales.sigma, rtol=5.0 / math.sqrt(2 * 4000))
    a, b, c = (DrydenTurbulence(scales, s) for s in (3, 3, 4))
    ga = np.array([a.step(5.0, 0.01) for _ in range(50)])
    np.testing.assert_array_equal(ga, [b.step(5.0, 0.01) for _ in range(50)])
    assert not np.allclose(ga, [c.step(5.0, 0.01) for _ in range(50)])


def test_hover_uses_the_floor_of_the_convection_speed():
    scales = low_altitude_scales(10.0, 5.0)
    a, b = DrydenTurbulence(scales, 1, min_speed=2.0), DrydenTurbulence(scales, 1, min_speed=2.0)
    np.testing.assert_array_equal([a.step(0.0, 0.01) for _ in range(5)], [b.step(2.0, 0.01) for _ in range(5)])


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda: low_altitude_scales(2.0, 5.0), "'turbulence_altitude' must be in [3.05, 304.8] m"),
        (lambda: low_altitude_scales(400.0, 5.0), "'turbulence_altitude' must be in"),
        (lambda: low_altitude_scales(float("nan"), 5.0), "'turbulence_altitude' must be in"),
        (lambda: low_altitude_scales(10.0, -1.0), "'turbulence_w20' must be a wind speed >= 0 m/s, got -1.0"),
        (lambda: DrydenTurbulence(low_altitude_scales(10.0, 1.0), 0, min_speed=0.0), "'turbulence_min_speed'"),
    ],
)
def test_bad_turbulence_parameters_are_refused(call, needle):
    with pytest.raises(ConfigError) as exc:
        call()
    assert needle in str(exc.value)
