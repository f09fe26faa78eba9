"""Certificates against analytic values and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from heli_lmi_ros.certify.continuous import (
    ClosedLoop,
    closed_loop,
    hinf_norm,
    product_set_bound,
    step_set_worst_case,
    sweep_norm,
)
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
