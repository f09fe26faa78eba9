"""The tracking design: authority by the rigorous certificate, affinity of the step response in L, robustness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import cholesky, expm

from heli_lmi_ros.analysis.compare import scatter_max_real_eig
from heli_lmi_ros.core.reference import state_space
from heli_lmi_ros.design.tracking import (
    GRID_MARGIN,
    TrackingConfig,
    affine_maps,
    feedforward,
    grid_peak,
    least_squares_L,
    step_basis,
    unvec,
    vec,
)
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate


def test_default_is_the_tracking_design_and_uses_its_authority(tracking):
    design, gains, c = tracking
    assert gains.design == "tracking" and design.tracking.authority_margin == 0.8
    bound = np.array(c["step_set_bound"])
    # The rigorous bound (grid peak + inter-sample + tail) meets the margin, and the margin is used.
    assert bound.max() <= 0.8 and bound.max() >= 0.8 * (1 - 2 * GRID_MARGIN)
    assert c["hurwitz"] and c["decay_rate"] >= design.tracking.decay_rate
    # gamma is the computed norm of the final loop, never a claim beyond it.
    assert gains.gamma == pytest.approx(c["hinf_norm"], rel=1e-6)
    # one stage-1 SDP per weight the scalar search tried, and the scalar search reports one q
    assert gains.solves == len(gains.report["q_search"]) and isinstance(gains.report["integral_weight_q"], float)


def test_a_smaller_margin_is_met_too():
    design = build_design(validate({**IDEAL_PARAMS, "authority_margin": 0.4}))
    gains, c = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    assert 0.4 * (1 - 2 * GRID_MARGIN) <= max(c["step_set_bound"]) <= 0.4


def _simulate(sys, K, L, omega, c, t):
    """u(t) and e(t) = r - x_t from trim for the step target c: exact ZOH of the loop + reference models."""
    A_r, B_r, C_r = state_space(omega)
    N, p = sys.A_a.shape[0], sys.p
    F = np.block([[sys.A_a + sys.B2 @ K, (sys.B1 + sys.B2 @ L) @ C_r], [np.zeros((2 * p, N)), A_r]])
    G = np.concatenate([np.zeros(N), B_r @ c])
    dt = t[1] - t[0]
    E = expm(np.block([[F, G[:, None]], [np.zeros((1, F.shape[0] + 1))]]) * dt)
    z = np.zeros(F.shape[0] + 1)
    z[-1] = 1.0
    us, es = [], []
    for _ in t:
        z = E @ z
        x_a, s = z[:N], z[N:-1]
        us.append(K @ x_a + L @ C_r @ s)
        es.append(C_r @ s - sys.C_t @ x_a[: sys.n])
    return np.array(us), np.array(es)


def test_step_response_is_affine_in_L_and_matches_simulation(tracking, rng):
    design, gains, _ = tracking
    sys, K = design.system, gains.K
    basis = step_basis(sys, K, design.omega, 3.0, 0.01)
    maps = affine_maps(sys, K, basis, design.R)
    T, m, p = basis.t.size, sys.m, sys.p
    Rh = cholesky(design.R, lower=False)
    Rm12 = np.linalg.inv(Rh)
    L1, L2 = rng.normal(size=(m, p)), rng.normal(size=(m, p))

    def H(L):  # H(t) R^-1/2, (T, m, p)
        return (maps["Gh"] @ vec(L) + maps["hh"]).reshape(T, m, p)

    def E(L):  # R^1/2 E(t) R^-1/2, (T, p, p)
        return (maps["Ge"] @ vec(L) + maps["he"]).reshape(T, p, p) / np.sqrt(0.01)

    # affine: the map of a combination is the combination of the maps
    a = 0.3
    assert np.allclose(H(a * L1 + (1 - a) * L2), a * H(L1) + (1 - a) * H(L2), atol=1e-12)
    # against an independent simulation for a step target on the boundary of E(R)
    k = 2
    c = Rm12[:, k]
    u_sim, e_sim = _simulate(sys, K, L1, design.omega, c, basis.t)
    assert np.allclose(H(L1)[:, :, k], u_sim, atol=1e-9 * np.abs(u_sim).max())
    assert np.allclose(np.linalg.solve(Rh, E(L1)[:, :, k].T).T, e_sim, atol=1e-9 * np.abs(e_sim).max())


def test_feedforward_program_is_the_least_squares_fit_when_the_authority_is_loose(tracking):
    design, gains, _ = tracking
    sys = design.system
    maps = affine_maps(sys, gains.K, step_basis(sys, gains.K, design.omega, 12.0, 0.02), design.R)
    L_ls = least_squares_L(maps, sys.m)
    L_free, cost_free, _ = feedforward(maps, sys.m, 100.0)
    cost_ls = float(np.sum((maps["Ge"] @ vec(L_ls) + maps["he"]) ** 2))
    # The same convex quadratic: Clarabel's optimum and the normal equations agree.
    assert cost_free == pytest.approx(cost_ls, rel=1e-6)
    assert np.allclose(L_free, L_ls, atol=1e-4 * np.abs(L_ls).max())
    # A tight authority is met on the grid and costs tracking.
    tight = 0.9 * grid_peak(maps, L_ls, sys.m).max()  # above the L-independent steady state
    L_t, cost_t, _ = feedforward(maps, sys.m, tight)
    assert grid_peak(maps, L_t, sys.m).max() <= tight * (1 + 1e-6) and cost_t > cost_ls
    assert np.array_equal(unvec(vec(L_t), sys.m), L_t)


def test_stable_for_500_scattered_models(tracking):
    design, gains, _ = tracking
    worst = scatter_max_real_eig(design, gains.K)
    assert worst.size == 500 and worst.max() < 0.0


def test_unstabilisable_plant_is_infeasible_with_the_reason():
    from models import no_controls

    from heli_lmi_ros.core.augmentation import augment
    from heli_lmi_ros.design.tracking import synthesize_tracking
    from heli_lmi_ros.model.hover import parse_model

    sys = augment(parse_model(no_controls(), "no_controls.yaml"))
    design = build_design(validate(IDEAL_PARAMS))
    g = synthesize_tracking(sys, design.R, design.omega, TrackingConfig())
    assert g.status == "infeasible" and g.K is None and "not stabilisable" in g.reason


def test_sector_lmi_gives_the_damping(tracking):
    design = tracking[0]
    from heli_lmi_ros.design.tracking import StateFeedbackLMI

    cfg = TrackingConfig(min_damping=0.5)
    K, _, status = StateFeedbackLMI(design.system, design.R, cfg).solve(10.0)
    assert K is not None, status
    ev = np.linalg.eigvals(design.system.A_a + design.system.B2 @ K)
    # every pole in the sector: damping -Re/|lambda| >= 0.5, and Re <= -alpha
    assert np.all(-ev.real / np.abs(ev) >= 0.5 - 1e-6) and ev.real.max() <= -cfg.decay_rate
    # without the sector the open loop's lightly damped flapping modes stay below 0.5
    K0, _, _ = StateFeedbackLMI(design.system, design.R, TrackingConfig()).solve(10.0)
    ev0 = np.linalg.eigvals(design.system.A_a + design.system.B2 @ K0)
    assert np.min(-ev0.real / np.abs(ev0)) < 0.5


def test_one_integral_weight_per_channel_weights_each_integral_alone(tracking):
    design = tracking[0]
    from heli_lmi_ros.design.tracking import StateFeedbackLMI

    lmi = StateFeedbackLMI(design.system, design.R, TrackingConfig())
    K_scalar, _, _ = lmi.solve(10.0)
    K_equal, _, _ = lmi.solve(np.full(design.system.p, 10.0))
    # a scalar q is the vector of equal q_j (two solves of one SDP agree to Clarabel's accuracy, ~1e-6 of |K|)
    assert np.allclose(K_scalar, K_equal, rtol=0.0, atol=1e-5 * np.abs(K_scalar).max())
    K_psi, _, _ = lmi.solve(np.array([10.0, 10.0, 10.0, 100.0]))
    j = design.system.n + design.system.tracked.index("psi")  # column of the psi error integral in x_a
    others = [k for k in range(design.system.n, design.system.n + design.system.p) if k != j]
    # a heavier psi integral weight raises the feedback on that integral far more than on the others
    rise = np.abs(K_psi).sum(axis=0) / np.abs(K_scalar).sum(axis=0)
    assert rise[j] > 2.0 * rise[others].max()


def test_per_channel_search_tracks_better_within_the_same_authority(tracking, monkeypatch):
    from heli_lmi_ros.design import tracking as td

    g0 = tracking[1]
    solve, stage1 = td.StateFeedbackLMI.solve, []

    def counted(self, q):
        stage1.append(q)
        return solve(self, q)

    monkeypatch.setattr(td.StateFeedbackLMI, "solve", counted)
    # the per-channel gains buy their tracking with margin: PM 41.9 deg and 8.7 ms of extra delay on the
    # ideal loop sampled at 100 Hz; the search itself is under test, so the margin requirements are off
    no_margins = {"margin_phase_deg": 0.0, "margin_delay": 0.0, "margin_gain_db": 0.0, "margin_disk_gain_db": 0.0}
    params = validate({**IDEAL_PARAMS, "integral_weight_search": "per_channel", **no_margins})
    d = build_design(params)
    gains, certs = run_synthesis(d, arbitrary_references=False)
    assert gains.status == "certified", gains.reason
    # every stage-1 SDP is counted: the scalar search's and the per-channel search's
    assert gains.solves == len(stage1) > len(gains.report["q_search"])
    assert isinstance(gains.report["integral_weight_q"], list) and all(
        type(v) is float for v in gains.report["integral_weight_q"]
    )
    q = np.array(gains.report["integral_weight_q"])
    assert q.shape == (d.system.p,) and gains.report["weight_search"] == "per_channel"
    lo, hi = d.tracking.integral_range
    assert np.all((q >= lo) & (q <= hi)) and np.ptp(np.log(q)) > 0.5  # the channels did get weights of their own
    # the search starts from the scalar design's q and keeps only improvements: a lower stage-2 cost
    # under the same rigorous authority bound
    assert gains.report["tracking_cost"] < 0.9 * g0.report["tracking_cost"]
    assert max(certs["step_set_bound"]) <= d.tracking.authority_margin


def _search(design, q0, cfg, u_max, monkeypatch, stage1_fails=lambda q: False):
    """per_channel_weights on the nominal system, recording each stage-1 point, its K and its stage-2 cost."""
    from heli_lmi_ros.design import tracking as td

    lmi = td.StateFeedbackLMI(design.system, design.R, cfg)
    solve, stage2, calls = lmi.solve, td.feedforward, []

    def spy_solve(q):
        out = (None, None, "injected stage-1 failure") if stage1_fails(q) else solve(q)
        calls.append({"q": np.array(q, dtype=float), "K": out[0], "cost": math.inf})
        return out

    def spy_feedforward(maps, m, u_max, solver):
        assert solver == cfg.solver
        L, cost, status = stage2(maps, m, u_max, solver)
        calls[-1]["cost"] = cost  # inf when stage 2 failed
        return L, cost, status

    monkeypatch.setattr(lmi, "solve", spy_solve)
    monkeypatch.setattr(td, "feedforward", spy_feedforward)
    return td.per_channel_weights(lmi, [design.system], design.R, design.omega, cfg, q0, u_max), calls


def _returns_its_best_point(found, calls):
    best = min(range(len(calls)), key=lambda i: calls[i]["cost"])
    q, K, _, _, solves = found
    assert solves == len(calls) and np.array_equal(q, calls[best]["q"]) and K is calls[best]["K"]
    return best


def test_per_channel_search_returns_the_best_point_it_evaluated(tracking, monkeypatch):
    design, gains, _ = tracking
    q0, p = gains.report["integral_weight_q"], design.system.p
    # log q_j within log 2 of the scalar design's q; xatol 1.0 leaves two or three trials per channel
    cfg = dataclasses.replace(design.tracking, integral_range=(q0 / 2, 2 * q0), search_xtol=1.0)
    found, calls = _search(design, q0, cfg, design.tracking.authority_margin * (1 - GRID_MARGIN), monkeypatch)
    assert np.array_equal(calls[0]["q"], np.full(p, q0)) and len(calls) > 1 + p
    assert all(np.all((c["q"] >= q0 / 2) & (c["q"] <= 2 * q0)) for c in calls)
    best = _returns_its_best_point(found, calls)
    assert calls[best]["cost"] < calls[0]["cost"]  # a per-channel weight tracks better than the common one


def test_per_channel_search_keeps_a_weight_that_found_nothing_lower(tracking, monkeypatch):
    design, gains, _ = tracking
    q0, p = gains.report["integral_weight_q"], design.system.p
    cfg = dataclasses.replace(design.tracking, integral_range=(q0 / 2, 2 * q0), search_xtol=1.5)
    # bounded Brent stops at its first golden-section point when xatol >= 0.93 (b - a) (here b - a = 2 log 2)
    q_trial = q0 * 2.0 ** (3.0 - math.sqrt(5.0) - 1.0)
    u_max = design.tracking.authority_margin * (1 - GRID_MARGIN)
    # stage 1 fails (injected) while q_1 = q0: at the start point and at channel 0's only trial
    found, calls = _search(design, q0, cfg, u_max, monkeypatch, stage1_fails=lambda q: q[1] == q0)
    assert len(calls) == 1 + p
    assert all(c["q"][j] == pytest.approx(q_trial, rel=1e-12) for j, c in enumerate(calls[1:]))
    _returns_its_best_point(found, calls)
    q = found[0]
    assert q[0] == q0 and q[1] == calls[2]["q"][1]  # channel 0 keeps q0; channel 1's feasible trial is taken
    # no weight passes stage 2 when the authority is far below the steady-state commands: no point at all
    found, calls = _search(design, q0, cfg, 1e-3, monkeypatch)
    assert found is None and len(calls) == 1 + p and all(c["K"] is not None and c["cost"] == math.inf for c in calls)


def test_failed_stage_2_names_the_integral_weights(tracking, monkeypatch):
    from heli_lmi_ros.design import tracking as td

    design = tracking[0]
    cfg = dataclasses.replace(design.tracking, weight_search="per_channel")
    args = (design.system, design.R, design.omega, cfg)
    monkeypatch.setattr(td, "per_channel_weights", lambda *a: None)  # no trial passed stage 2
    g = td.synthesize_tracking(*args)
    assert g.status == "numerical_failure" and g.K is None and g.design == "tracking" and not g.report
    assert g.reason == "tracking design: stage 2 failed at every integral weight of the per-channel search"
    q = np.array([10.0, 20.0, 30.0, 40.0])
    monkeypatch.setattr(td, "per_channel_weights", lambda lmi, *a: (q, *lmi.solve(q), 1))
    monkeypatch.setattr(td, "feedforward", lambda *a: (None, math.inf, "injected"))  # the final stage 2 fails
    g = td.synthesize_tracking(*args)
    assert g.status == "numerical_failure" and g.design == "tracking" and not g.report
    assert g.reason == "tracking design: the feedforward program failed at q=(10, 20, 30, 40) (injected)"
