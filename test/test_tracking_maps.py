"""The tracking design's numpy stages: step bases, the affine maps of L, their stacking, peaks and least squares.

No SDP: K is a continuous or discrete LQR gain (scipy's Riccati solvers).  The referees simulate the loop
itself with scipy (``signal.lsim`` of the loop driven by the reference model, ``cont2discrete`` and a
hand-written sampled loop with delayed feedforward taps), measure costs and peaks through the symmetric
square root of R (``sqrtm``, not the module's Cholesky factor), and solve least squares by ``lstsq``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal
from scipy.linalg import solve_continuous_are, solve_discrete_are, sqrtm

from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.design.tracking import (
    TrackingConfig,
    affine_maps,
    grid_peak,
    least_squares_L,
    lmi_eigs,
    merge_maps,
    stacked_maps,
    step_basis,
    step_responses,
    sym_stack,
    unvec,
    vec,
    vertex_lmis,
)

#: Reference-model bandwidths (rad/s) and a tilted step set: each R-dependent map sees its off-diagonal.
OMEGA = np.array([3.0, 1.5])
R = np.array([[2.0, 0.6], [0.6, 1.0]])
#: Agreement of two exact (matrix-exponential) computations of the same response: a few hundred steps of
#: products of matrices of norm about 1, each exact to a few eps: 1e-9 leaves a factor 1e4 of room.
EXACT = 1e-9


def plant(a12: float = 0.5) -> TrackingSystem:
    """Three states, two of them tracked, three inputs (m != p catches a swapped dimension), both integrals."""
    A = np.array([[-1.0, a12, 0.0], [0.2, -2.0, 1.0], [0.0, -1.0, -0.5]])
    B = np.array([[1.0, 0.3, -0.5], [0.0, 1.0, 0.4], [0.2, 0.0, 1.0]])
    n, p = 3, 2
    return TrackingSystem(
        A_a=np.block([[A, np.zeros((n, p))], [-np.eye(p, n), np.zeros((p, p))]]),
        B1=np.vstack([np.zeros((n, p)), np.eye(p)]),
        B2=np.vstack([B, np.zeros((p, 3))]),
        C=np.hstack([-np.eye(p, n), np.zeros((p, p))]),
        D1=np.eye(p),
        D2=np.zeros((p, 3)),
        C_t=np.eye(p, n),
        tracked=("x1", "x2"),
        state_names=("x1", "x2", "x3", "int_x1", "int_x2"),
        input_names=("u1", "u2", "u3"),
    )


def lqr(sys: TrackingSystem) -> np.ndarray:
    """Continuous LQR gain on (A_a, B2), identity weights: a stabilising K (m, N)."""
    P = solve_continuous_are(sys.A_a, sys.B2, np.eye(5), np.eye(3))
    return -sys.B2.T @ P


def sampled(sys: TrackingSystem, Ts: float) -> TrackingSystem:
    """The ZOH of the continuous plant (A_a, [B1 B2]) at period Ts, as a sampled design model."""
    Ad, Bd, *_ = signal.cont2discrete((sys.A_a, np.hstack([sys.B1, sys.B2]), sys.C, np.zeros((2, 5))), Ts)
    return replace(sys, A_a=Ad, B1=Bd[:, :2], B2=Bd[:, 2:], Ts=Ts)


def dlqr(sys: TrackingSystem) -> np.ndarray:
    """Discrete LQR gain of a sampled model, identity weights (m, N)."""
    P = solve_discrete_are(sys.A_a, sys.B2, np.eye(5), np.eye(3))
    return -np.linalg.solve(np.eye(3) + sys.B2.T @ P @ sys.B2, sys.B2.T @ P @ sys.A_a)


def continuous_steps(sys, K, L, t, omega=OMEGA):
    """x_a(t) and r(t) for a unit step target on each channel: scipy's lsim of the loop and reference model.

    Returns x of shape (T, N, p) and r of shape (T, p) (channel j's step only).
    """
    N = sys.A_a.shape[0]
    F = sys.A_a + sys.B2 @ K
    x, r = np.empty((t.size, N, omega.size)), np.empty((t.size, omega.size))
    for j, w in enumerate(omega):
        b = sys.B1[:, j] + sys.B2 @ L[:, j]
        A = np.zeros((N + 2, N + 2))
        A[:N, :N], A[:N, N] = F, b
        A[N:, N:] = [[0.0, 1.0], [-w * w, -2.0 * w]]
        B = np.zeros((N + 2, 1))
        B[N + 1, 0] = w * w
        _, _, states = signal.lsim((A, B, np.eye(N + 2), np.zeros((N + 2, 1))), np.ones(t.size), t)
        x[:, :, j], r[:, j] = states[:, :N], states[:, N]
    return x, r


def sampled_loop(sys, K, taps, lags, steps):
    """x_a,k and r_k, k = 1 .. steps, of ``u_k = K x_k + sum_c L_c r_{k - lag_c}`` for a unit step on each channel.

    The reference model is sampled by ``cont2discrete`` (ZOH of its constant target), r_k is its output
    at sample k, and ``x_{k+1} = A_a x_k + B1 r_k + B2 u_k``; ``taps`` holds the L_c (m, p).
    """
    N, p = sys.A_a.shape[0], OMEGA.size
    x_out, r_out, u_out = np.empty((steps, N, p)), np.empty((steps, p)), np.empty((steps, sys.m, p))
    for j, w in enumerate(OMEGA):
        model = (np.array([[0.0, 1.0], [-w * w, -2.0 * w]]), np.array([[0.0], [w * w]]), np.eye(1, 2), np.zeros((1, 1)))
        Ad, Bd, Cd, _, _ = signal.cont2discrete(model, sys.Ts)
        s, x = np.zeros(2), np.zeros(N)
        r_hist = []
        for k in range(steps + 1):
            r_hist.append(float(Cd[0] @ s))
            ref = np.zeros(p)
            u = K @ x
            for L_c, lag in zip(taps, lags, strict=True):
                if k - lag >= 0:
                    ref[j] = r_hist[k - lag]
                    u = u + L_c @ ref
            if k > 0:
                x_out[k - 1, :, j], r_out[k - 1, j], u_out[k - 1, :, j] = x, r_hist[k], u
            x = sys.A_a @ x + sys.B1[:, j] * r_hist[k] + sys.B2 @ u
            s = Ad @ s + Bd[:, 0]
    return x_out, r_out, u_out


def referee_costs(sys, x, r, u, dt, R=R):
    """Per-sample ``dt ||S E S^-1||_F^2`` and row norms of ``H S^-1`` with S = sqrtm(R): (T,), (T, m)."""
    S = sqrtm(R).real
    Si = np.linalg.inv(S)
    p = R.shape[0]
    Cx = np.hstack([sys.C_t, np.zeros((p, p))])
    E = np.einsum("tj,kj->tkj", r, np.eye(p)) - np.einsum("kn,tnj->tkj", Cx, x)
    return dt * np.sum((S @ E @ Si) ** 2, axis=(1, 2)), np.linalg.norm(u @ Si, axis=2)


def test_step_basis_is_the_simulated_loop_affine_in_L(rng):
    sys = plant()
    K = lqr(sys)
    dt, horizon = 0.01, 3.0
    basis = step_basis(sys, K, OMEGA, horizon, dt)
    t = dt * np.arange(1, 301)
    np.testing.assert_array_equal(basis.t, t)
    assert basis.P.shape == (300, 5, 2) and basis.Q.shape == (300, 5, 3, 2) and basis.g.shape == (300, 2)
    # the critically damped reference model's unit step, in closed form
    wt = np.outer(t, OMEGA)
    np.testing.assert_allclose(basis.g, 1.0 - np.exp(-wt) * (1.0 + wt), rtol=0, atol=EXACT)
    for L in (np.zeros((3, 2)), rng.normal(size=(3, 2))):
        x, r = continuous_steps(sys, K, L, np.concatenate([[0.0], t]))
        np.testing.assert_allclose(basis.g, r[1:], rtol=0, atol=EXACT)
        np.testing.assert_allclose(basis.P + np.einsum("tnij,ij->tnj", basis.Q, L), x[1:], rtol=0, atol=EXACT)


@pytest.mark.parametrize("lags", [(0,), (0, 2, 5)])
def test_sampled_maps_are_the_sampled_loop_with_delayed_taps(rng, lags):
    """A sampled model's basis is the loop as the controller runs it, each tap its reference delayed by its lag."""
    sys = sampled(plant(), 0.05)
    K = dlqr(sys)
    basis = step_basis(sys, K, OMEGA, 2.0, dt=123.0)  # dt unused: the model's own samples
    np.testing.assert_allclose(basis.t, 0.05 * np.arange(1, 41), rtol=1e-15, atol=0)
    taps = [rng.normal(size=(3, 2)) for _ in lags]
    x, r, u = sampled_loop(sys, K, taps, lags, 40)
    np.testing.assert_allclose(basis.g, r, rtol=0, atol=EXACT)
    if lags == (0,):
        np.testing.assert_allclose(basis.P + np.einsum("tnij,ij->tnj", basis.Q, taps[0]), x, rtol=0, atol=EXACT)
    maps = affine_maps(sys, K, basis, R, lags)
    l = np.concatenate([vec(L_c) for L_c in taps])
    assert maps["Ge"].shape == (40 * 4, 3 * 2 * len(lags)) and maps["Gh"].shape == (40 * 6, 3 * 2 * len(lags))
    cost, rows = referee_costs(sys, x, r, u, 0.05)
    e = (maps["Ge"] @ l + maps["he"]).reshape(40, 2, 2)
    np.testing.assert_allclose(np.sum(e**2, axis=(1, 2)), cost, rtol=1e-8, atol=EXACT)
    h = (maps["Gh"] @ l + maps["hh"]).reshape(40, 3, 2)
    np.testing.assert_allclose(np.linalg.norm(h, axis=2), rows, rtol=1e-8, atol=EXACT)
    np.testing.assert_allclose(grid_peak(maps, np.hstack(taps), 3), rows.max(axis=0), rtol=1e-8)
    assert maps["p"] == 2


def test_affine_maps_of_a_continuous_loop_give_its_cost_and_peaks(rng):
    sys = plant()
    K, L = lqr(sys), rng.normal(size=(3, 2))
    dt = 0.02
    basis = step_basis(sys, K, OMEGA, 4.0, dt)
    maps = affine_maps(sys, K, basis, R)
    x, r = continuous_steps(sys, K, L, dt * np.arange(0, 201))
    u = np.einsum("in,tnj->tij", K, x[1:]) + r[1:, None, :] * L
    cost, rows = referee_costs(sys, x[1:], r[1:], u, dt)
    e = (maps["Ge"] @ vec(L) + maps["he"]).reshape(200, 2, 2)
    np.testing.assert_allclose(np.sum(e**2, axis=(1, 2)), cost, rtol=1e-8, atol=EXACT)
    h = (maps["Gh"] @ vec(L) + maps["hh"]).reshape(200, 3, 2)
    np.testing.assert_allclose(np.linalg.norm(h, axis=2), rows, rtol=1e-8, atol=EXACT)
    np.testing.assert_allclose(grid_peak(maps, L, 3), rows.max(axis=0), rtol=1e-8)


def test_step_responses_of_several_loops_are_each_loops_cost_and_peak(rng):
    cfg = TrackingConfig(horizon=3.0, dt=0.015)
    systems = [plant(0.5), plant(-0.8), plant(1.5)]
    K, L = lqr(systems[0]), rng.normal(size=(3, 2))
    cost, peak = step_responses(systems, K, L, R, OMEGA, cfg)
    assert cost.shape == (3,) and peak.shape == (3, 3)
    t = 0.015 * np.arange(0, 201)
    for s, sys in enumerate(systems):
        x, r = continuous_steps(sys, K, L, t)
        u = np.einsum("in,tnj->tij", K, x[1:]) + r[1:, None, :] * L
        c_ref, rows = referee_costs(sys, x[1:], r[1:], u, 0.015)
        assert cost[s] == pytest.approx(c_ref.sum(), rel=1e-8)
        np.testing.assert_allclose(peak[s], rows.max(axis=0), rtol=1e-8)


def test_the_responses_of_one_loop_with_three_channels(rng):
    """Every state tracked (p = m = 3): each channel's own reference model and feedforward column."""
    base = plant()
    n = 3
    sys = replace(
        base,
        A_a=np.block([[base.A_a[:n, :n], np.zeros((n, n))], [-np.eye(n), np.zeros((n, n))]]),
        B1=np.vstack([np.zeros((n, n)), np.eye(n)]),
        B2=np.vstack([base.B2[:n], np.zeros((n, 3))]),
        C=np.hstack([-np.eye(n), np.zeros((n, n))]),
        D1=np.eye(n),
        D2=np.zeros((n, 3)),
        C_t=np.eye(n),
        tracked=("x1", "x2", "x3"),
        state_names=("x1", "x2", "x3", "int_x1", "int_x2", "int_x3"),
    )
    Q = solve_continuous_are(sys.A_a, sys.B2, np.eye(6), np.eye(3))
    K, L = -sys.B2.T @ Q, rng.normal(size=(3, 3))
    omega, R3 = np.array([3.0, 1.5, 0.8]), np.array([[2.0, 0.6, 0.1], [0.6, 1.0, 0.2], [0.1, 0.2, 0.5]])
    cfg = TrackingConfig(horizon=2.0, dt=0.02)
    cost, peak = step_responses([sys], K, L, R3, omega, cfg)
    x, r = continuous_steps(sys, K, L, 0.02 * np.arange(0, 101), omega)
    basis = step_basis(sys, K, omega, 2.0, 0.02)
    np.testing.assert_allclose(basis.g, r[1:], rtol=0, atol=EXACT)
    np.testing.assert_allclose(basis.P + np.einsum("tnij,ij->tnj", basis.Q, L), x[1:], rtol=0, atol=EXACT)
    u = np.einsum("in,tnj->tij", K, x[1:]) + r[1:, None, :] * L
    c_ref, rows = referee_costs(sys, x[1:], r[1:], u, 0.02, R3)
    assert cost.shape == (1,) and cost[0] == pytest.approx(c_ref.sum(), rel=1e-8)
    np.testing.assert_allclose(peak[0], rows.max(axis=0), rtol=1e-8)


def test_stacked_maps_keep_the_first_cost_and_every_systems_cones(rng):
    cfg = TrackingConfig(horizon=1.0, dt=0.05)
    systems = [plant(0.5), plant(-0.8)]
    K, L = lqr(systems[0]), rng.normal(size=(3, 2))
    stacked = stacked_maps(systems, K, R, OMEGA, cfg)
    each = [affine_maps(s, K, step_basis(s, K, OMEGA, 1.0, 0.05), R) for s in systems]
    for key in ("Ge", "he"):
        np.testing.assert_array_equal(stacked[key], each[0][key])
    np.testing.assert_array_equal(stacked["Gh"], np.vstack([each[0]["Gh"], each[1]["Gh"]]))
    np.testing.assert_array_equal(stacked["hh"], np.concatenate([each[0]["hh"], each[1]["hh"]]))
    assert merge_maps(each).keys() == stacked.keys() == {"Ge", "he", "Gh", "hh", "p"}
    # a sampled design's taps: the maps of the configured lags
    sampled_sys = sampled(systems[0], 0.05)
    Kd = dlqr(sampled_sys)
    taps = stacked_maps([sampled_sys], Kd, R, OMEGA, replace(cfg, lags=(0, 3)))
    ref = affine_maps(sampled_sys, Kd, step_basis(sampled_sys, Kd, OMEGA, 1.0, 0.05), R, (0, 3))
    assert taps["Ge"].shape == (20 * 4, 12)
    for key in ("Ge", "he", "Gh", "hh"):
        np.testing.assert_array_equal(taps[key], ref[key])
    # the stacked peak is the worse system's, each from its own simulated loop
    peaks = [grid_peak(m, L, 3) for m in each]
    np.testing.assert_array_equal(grid_peak(stacked, L, 3), np.maximum(*peaks))
    np.testing.assert_allclose(step_responses(systems, K, L, R, OMEGA, cfg)[1], peaks, rtol=1e-8)


def test_least_squares_L_is_lstsq_and_c_contiguous(rng):
    sys = plant()
    K = lqr(sys)
    maps = affine_maps(sys, K, step_basis(sys, K, OMEGA, 2.0, 0.02), R)
    L = least_squares_L(maps, 3)
    ref = np.linalg.lstsq(maps["Ge"], -maps["he"], rcond=None)[0]
    assert L.shape == (3, 2) and L.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(vec(L), ref, rtol=1e-8, atol=1e-10)
    cost = float(np.sum((maps["Ge"] @ vec(L) + maps["he"]) ** 2))
    for _ in range(5):  # and it is the minimum: any step away costs more
        other = L + 1e-3 * rng.normal(size=L.shape)
        assert np.sum((maps["Ge"] @ vec(other) + maps["he"]) ** 2) > cost


def test_vec_is_column_major_and_unvec_inverts_it():
    L = np.arange(6.0).reshape(3, 2)  # [[0, 1], [2, 3], [4, 5]]
    np.testing.assert_array_equal(vec(L), [0.0, 2.0, 4.0, 1.0, 3.0, 5.0])
    back = unvec(vec(L), 3)
    np.testing.assert_array_equal(back, L)
    assert back.flags["C_CONTIGUOUS"] and unvec(np.arange(6.0), 2).tolist() == [[0, 2, 4], [1, 3, 5]]


def _rotation(a: float, b: float) -> np.ndarray:
    """The normal matrix [[a, b], [-b, a]]: eigenvalues a +- j b."""
    return np.array([[a, b], [-b, a]])


def test_lmi_eigs_are_the_closed_forms_of_a_normal_loop():
    """With X = I and a normal closed loop [[a, b], [-b, a]] (A_a + B2 K, B2 = I) the LMIs are diagonalisable by hand.

    The decay LMI is ``2 (a + alpha) I + Bw Bw^T`` (largest eigenvalue ``2 (a + alpha) + ||Bw||^2``), the sector's
    ``[[2 a s I, 2 b c J], [-2 b c J, 2 a s I]]`` with J the unit rotation: ``2 (a s + |b| c)``.
    """
    Bw = np.array([[0.3], [0.4]])  # ||Bw||^2 = 0.25
    loops = [_rotation(-1.0, 3.0), _rotation(-2.0, 0.5), _rotation(-0.5, -0.2)]
    A_a = np.array([M - np.diag([0.5, -0.25]) for M in loops])  # K = diag(0.5, -0.25) puts the loop back
    B2 = np.repeat(np.eye(2)[None], 3, axis=0)
    K = np.diag([0.5, -0.25])
    for alpha, zeta in ((0.0, 0.0), (0.7, 0.6), (1.9, 0.1)):
        cfg = TrackingConfig(decay_rate=alpha, min_damping=zeta)
        s, c = math.sqrt(1.0 - zeta * zeta), zeta
        decay = [2.0 * (M[0, 0] + alpha) + 0.25 for M in loops]
        sector = [2.0 * (M[0, 0] * s + abs(M[0, 1]) * c) for M in loops] if zeta > 0.0 else [-math.inf] * 3
        got = lmi_eigs(A_a, B2, np.eye(2), K, Bw, cfg)
        np.testing.assert_allclose(got, np.maximum(decay, sector), rtol=1e-12, atol=1e-14)
        lmis = vertex_lmis(A_a[0], B2[0], np.eye(2), K, Bw, cfg, np.block)  # one system, unbatched
        assert len(lmis) == (2 if zeta > 0.0 else 1) and lmis[0].shape == (2, 2)
        assert np.linalg.eigvalsh(lmis[-1]).max() == pytest.approx(decay[0] if zeta == 0.0 else sector[0], abs=1e-13)
    # the first sector's 2 (a s + |b| c) is positive (damping 0.32 < 0.6), the decay LMI negative: the sector decides
    assert lmi_eigs(A_a[:1], B2[:1], np.eye(2), K, Bw, TrackingConfig(decay_rate=0.7, min_damping=0.6))[0] > 0.0


def test_vertex_lmis_use_a_general_X_and_the_input_matrix(rng):
    """A non-normal X, W = K X and a non-square B2: the decay LMI written out, and its sector block by block."""
    A, B2 = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    M_ = rng.normal(size=(3, 3))
    X, K, Bw = M_ @ M_.T + np.eye(3), rng.normal(size=(2, 3)), rng.normal(size=(3, 2))
    cfg = TrackingConfig(decay_rate=0.4, min_damping=0.3)
    decay, sector = vertex_lmis(A, B2, X, K @ X, Bw, cfg, np.block)
    M = A @ X + B2 @ K @ X
    np.testing.assert_allclose(decay, M + M.T + 0.8 * X + Bw @ Bw.T, rtol=1e-13, atol=1e-13)
    s = math.sqrt(1.0 - 0.09)
    np.testing.assert_allclose(sector[:3, :3], s * (M + M.T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sector[3:, 3:], s * (M + M.T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sector[:3, 3:], 0.3 * (M - M.T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sector[3:, :3], 0.3 * (M.T - M), rtol=1e-13, atol=1e-13)
    eig = lmi_eigs(A[None], B2[None], X, K, Bw, cfg)
    ref = max(np.linalg.eigvalsh((decay + decay.T) / 2).max(), np.linalg.eigvalsh((sector + sector.T) / 2).max())
    assert eig.shape == (1,) and eig[0] == pytest.approx(ref, rel=1e-12)


def test_sym_stack_is_each_symmetric_part(rng):
    M = rng.normal(size=(4, 3, 3))
    got = sym_stack(M)
    for k in range(4):
        np.testing.assert_array_equal(got[k], (M[k] + M[k].T) / 2.0)
