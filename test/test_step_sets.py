"""The exact step-set worst case over a stack of closed loops (``step_set_worst_cases``), against each loop alone.

The helicopter of the package at the vertices of an uncertainty set, under LQR gains from scipy's Riccati solver
(no SDP): stiff loops (||F|| ~ 1e4 1/s, sub-grids of many hundred intervals) with horizons of their own.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are

from heli_lmi_ros.certify import continuous
from heli_lmi_ros.certify.continuous import closed_loop, step_set_worst_case, step_set_worst_cases
from heli_lmi_ros.core.linalg import inverse_sqrt
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.design.robust_checks import vertex_systems
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

#: Cyclic gains and rotor lag +-40 %: 4 vertices whose loops settle at different times under one gain.
SET4 = {"uncertainty_groups": ["cyclic:Alon,Alat,Blon,Blat", "rotor_lag:tau_f"], "uncertainty_bounds": [0.4, 0.4]}


@pytest.fixture(scope="module")
def loops():
    """Return the nominal system and its four vertices, with LQR gains K of the nominal model and a feedforward L."""
    design = build_design(validate({**IDEAL_PARAMS, "design": "robust", **SET4}))
    sys = design.system
    P = solve_continuous_are(sys.A_a, sys.B2, np.eye(sys.A_a.shape[0]), np.eye(sys.m))
    K = -sys.B2.T @ P
    L = 0.1 * np.ones((sys.m, sys.p))
    systems = [sys, *vertex_systems(sys, design.vertices)]
    assert all(np.linalg.eigvals(closed_loop(s, K, L).A).real.max() < 0.0 for s in systems)
    return systems, K, L, design.R, design.omega


def test_the_stack_gives_each_loop_its_own_result(loops, monkeypatch):
    systems, K, L, R, omega = loops
    alone = [step_set_worst_case(s, K, L, R, omega) for s in systems]
    assert len({wc.horizon for wc in alone}) > 1  # the loops stop after different numbers of blocks
    monkeypatch.setattr(continuous, "STEP_SET_CHUNK", 2)  # three chunks, the last of one system
    stacked = step_set_worst_cases(systems[::-1], K, L, R, omega)[::-1]
    # each system's products are the ones it gets alone (slices of the same shapes): the same numbers
    for a, b in zip(alone, stacked, strict=True):
        for field in ("peak", "bound", "t_peak", "c_worst"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert a.horizon == b.horizon and a.dt == b.dt


def test_the_grid_peak_is_the_sampled_response_of_scipys_exponential(loops):
    systems, K, L, R, omega = loops
    A_r, B_r, C_r = state_space(omega)
    Rm12 = inverse_sqrt(R)
    Cu = np.hstack([K, L @ C_r])
    dt = 1e-3
    stacked = step_set_worst_cases(systems, K, L, R, omega, dt=dt)
    for sys, wc in ((systems[0], stacked[0]), (systems[-1], stacked[-1])):  # the nominal loop and a vertex's
        cl = closed_loop(sys, K, L)
        N, p = cl.A.shape[0], omega.size
        F = np.block([[cl.A, cl.B @ C_r], [np.zeros((2 * p, N)), A_r]])
        G = np.vstack([np.zeros((N, p)), B_r])
        # the step response from trim, exactly sampled: [Z; I]' = [[F, G], [0, 0]] [Z; I]
        n = F.shape[0]
        big = np.zeros((n + p, n + p))
        big[:n, :n], big[:n, n:] = F, G
        Phi = expm(big * dt)
        steps = round(wc.horizon / dt)
        Z = np.vstack([np.zeros((n, p)), np.eye(p)])
        peak, arg = np.zeros(K.shape[0]), np.zeros(K.shape[0], dtype=int)
        for k in range(1, steps + 1):
            Z = Phi @ Z
            val = np.linalg.norm(Cu @ Z[:n] @ Rm12, axis=1)
            arg = np.where(val > peak, k, arg)
            peak = np.maximum(peak, val)
        # two recursions of the same sampled loop, rounded differently: each step's product rounds at ~n eps of
        # ||Phi^j|| ||Z_0||, and at most ``steps`` of them add up (||Phi^j|| sampled at j = 2^i up to the horizon)
        powers = [Phi]
        while 2 ** len(powers) <= steps:
            powers.append(powers[-1] @ powers[-1])
        growth = max(np.linalg.norm(P, 2) for P in powers)
        rtol = steps * n * np.finfo(float).eps * growth
        np.testing.assert_allclose(wc.peak, peak, rtol=rtol, atol=0.0)
        np.testing.assert_array_equal(wc.t_peak, arg * dt)
        assert np.all(wc.bound >= wc.peak)
        # the worst targets lie on the boundary of E(R): c^T R c = 1
        np.testing.assert_allclose(np.linalg.norm(wc.c_worst @ np.linalg.cholesky(R), axis=1), 1.0, rtol=1e-12)


def test_the_curvature_maximum_is_that_of_every_step(loops, monkeypatch):
    systems, K, L, R, omega = loops
    got = step_set_worst_cases(systems, K, L, R, omega)

    def every_step(dd, E_sup, Yd, curv):  # the referee: ||Z' R^-1/2||_2 by SVD at every step, no bounds
        S, fine, M, coarse, p = Yd.shape
        steps = Yd.transpose(0, 3, 1, 2, 4).reshape(S, coarse * fine, M, p)  # time order a fine + c
        return (dd + E_sup[:, :, None] * np.linalg.norm(steps, 2, axis=(2, 3))[:, None, :]).max(axis=2)

    monkeypatch.setattr(continuous, "_curvature_sup", every_step)
    for a, b in zip(got, step_set_worst_cases(systems, K, L, R, omega), strict=True):
        # the bound's curvature term dt^2/8 sup||h''|| is ~1e-4 of the peak here: an SVD and an eigenvalue of the
        # Gram matrix agree to ~1e-15 of ||Z'||, far below it
        np.testing.assert_allclose(a.bound, b.bound, rtol=1e-12, atol=0.0)
        assert np.all(a.bound - a.peak > 1e-6 * a.peak)  # the curvature term is there to be checked
