"""The tracking design's stage 2 (the authority cones) and stage 3 (the weight search) on one-state loops.

One reference and one input make L a scalar l: each grid row's cone ``|g_r l + h_r| <= u_max`` is an
interval of l, so the program's optimum is the least-squares l clipped to the intersection of the intervals
of every system: a closed form against which the cone programs (Clarabel) and their cutting plane are judged.
Stage 3 runs on sampled models (stage 1 by Riccati, no SDP).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from models import scalar_tracking_system
from scipy.signal import cont2discrete

from heli_lmi_ros.design.tracking import (
    ConeSet,
    SampledStateFeedback,
    StateFeedbackLMI,
    TrackingConfig,
    _authority_weight,
    cone_limited_gains,
    cutting_plane_report,
    feedforward,
    grid_peak,
    least_squares_L,
    per_channel_weights,
    stacked_maps,
    step_responses,
)

pytestmark = pytest.mark.slow

K = np.array([[-2.0, 3.0]])  # s^2 - (a + b k1) s + b k2: stable for every b > 0 at a = -0.5
R = np.array([[4.0]])
OMEGA = np.array([2.0])
CFG = TrackingConfig(horizon=6.0, dt=0.02)
#: Clarabel's interior point ends within about 1e-8 relative of the optimum; the cone check allows 1e-7.
SOLVER = 1e-6


def system(b: float, a: float = -0.5):
    """``x' = a x + b u``, ``xi' = r - x``."""
    return scalar_tracking_system(np.array([[a, 0.0], [-1.0, 0.0]]), b)


def sampled(b: float, Ts: float = 0.05, a: float = -0.5):
    """The ZOH of :func:`system` at period Ts (its A_a, [B1 B2] over one period)."""
    s = system(b, a)
    Ad, Bd, *_ = cont2discrete((s.A_a, np.hstack([s.B1, s.B2]), s.C, np.zeros((2, 2))), Ts)
    return replace(s, A_a=Ad, B1=Bd[:, :1], B2=Bd[:, 1:], Ts=Ts)


def clipped_l(cost_maps, cone_maps, u_max):
    """The scalar program's optimum in closed form: the least-squares l clipped to every row's interval.

    Returns (l, lo, hi); l is None when the intervals do not meet.
    """
    Ge, he = cost_maps["Ge"][:, 0], cost_maps["he"]
    lo, hi = -math.inf, math.inf
    for maps in cone_maps:
        g, h = maps["Gh"][:, 0], maps["hh"]
        nz = g != 0.0
        ends = np.sort(np.vstack([(-u_max - h[nz]) / g[nz], (u_max - h[nz]) / g[nz]]), axis=0)
        lo, hi = max(lo, ends[0].max()), min(hi, ends[1].min())
        if np.any(np.abs(h[~nz]) > u_max):
            return None, lo, hi
    l_ls = -float(Ge @ he) / float(Ge @ Ge)
    return (min(max(l_ls, lo), hi) if lo <= hi else None), lo, hi


def cost_at(maps, l: float) -> float:
    return float(np.sum((maps["Ge"][:, 0] * l + maps["he"]) ** 2))


def test_feedforward_is_the_clipped_least_squares_l():
    maps = stacked_maps([system(1.0)], K, R, OMEGA, CFG)
    l_ls = float(least_squares_L(maps, 1)[0, 0])
    peak = float(grid_peak(maps, np.array([[l_ls]]), 1)[0])
    for u_max in (2.0 * peak, 0.8 * peak):  # loose: the least-squares fit; tight: clipped
        ref, lo, hi = clipped_l(maps, [maps], u_max)
        L, cost, status = feedforward(maps, 1, u_max)
        assert status == "optimal" and L.shape == (1, 1)
        assert L[0, 0] == pytest.approx(ref, rel=SOLVER)
        assert cost == pytest.approx(cost_at(maps, L[0, 0]), rel=1e-9)
        assert float(grid_peak(maps, L, 1)[0]) <= u_max * (1 + 1e-7)
    assert ref == hi or ref == lo  # the tight case binds
    # a cone no l meets: the intervals of the first rows exclude each other
    u_small = 1e-3
    assert clipped_l(maps, [maps], u_small)[0] is None
    L, cost, status = feedforward(maps, 1, u_small)
    assert L is None and cost == math.inf and status == "infeasible"


def test_a_cone_the_first_program_leaves_out_joins_in_the_next_round():
    """Two unknowns, cost ``||l - l0||^2`` with ``l0 = (0.1, -0.3)``, two scalar cones (u_max = 1).

    Cone 1, ``|l_1 - 2| <= 1``, is 1.9 at l0 (above u_max / 2: in the first program), which ends at
    (1, -0.3); cone 2, ``|2 l_1 + l_2 - 0.2| <= 1``, is 0.3 at l0 (left out) but 1.5 there, so it joins.
    The optimum of both by hand: l = (1, -0.8), where the KKT multipliers of ``l_1 >= 1`` and
    ``2 l_1 + l_2 <= 1.2`` are 3.8 and 1 (both positive: both cones bind).
    """
    maps = {
        "Ge": np.eye(2),
        "he": np.array([-0.1, 0.3]),
        "Gh": np.array([[1.0, 0.0], [2.0, 1.0]]),
        "hh": np.array([-2.0, -0.2]),
        "p": 1,
    }
    L, cost, status = feedforward(maps, 2, 1.0)
    assert status == "optimal" and L.shape == (2, 1)
    np.testing.assert_allclose(L[:, 0], [1.0, -0.8], rtol=0, atol=SOLVER)
    assert cost == pytest.approx(0.9**2 + 0.5**2, rel=SOLVER)
    rows = np.abs(maps["Gh"] @ L[:, 0] + maps["hh"])
    np.testing.assert_allclose(rows, [1.0, 1.0], rtol=0, atol=SOLVER)


def test_a_solver_cvxpy_lacks_is_named_in_the_status():
    maps = stacked_maps([system(1.0)], K, R, OMEGA, CFG)
    L, cost, status = feedforward(maps, 1, 0.45, solver="NO_SUCH_SOLVER")
    assert L is None and cost == math.inf
    assert status.startswith("solver_error: ") and "NO_SUCH_SOLVER" in status and "\n" not in status


def test_a_two_channel_feedforward_respects_every_cone_and_beats_every_feasible_point(rng):
    """p = m = 2: no closed form; every row's cone holds and random feasible points cost more."""
    from test_tracking_maps import OMEGA as OMEGA2
    from test_tracking_maps import R as R2
    from test_tracking_maps import lqr, plant

    sys = plant()
    maps = stacked_maps([sys], lqr(sys), R2, OMEGA2, replace(CFG, horizon=3.0))
    L_ls = least_squares_L(maps, 3)
    u_max = 0.7 * float(grid_peak(maps, L_ls, 3).max())
    L, cost, _ = feedforward(maps, 3, u_max)
    assert grid_peak(maps, L, 3).max() <= u_max * (1 + 1e-7)
    assert cost == pytest.approx(float(np.sum((maps["Ge"] @ L.reshape(-1, order="F") + maps["he"]) ** 2)), rel=1e-9)
    tried = 0
    for _ in range(400):
        other = L + 0.05 * rng.normal(size=L.shape)
        if grid_peak(maps, other, 3).max() <= u_max:
            tried += 1
            assert np.sum((maps["Ge"] @ other.reshape(-1, order="F") + maps["he"]) ** 2) >= cost * (1 - 1e-9)
    assert tried > 10


@pytest.mark.parametrize("cuts", [True, False])
def test_the_cone_set_reaches_the_all_system_optimum(cuts):
    systems = [system(b) for b in (1.0, 0.8, 1.6, 1.2)]
    cfg = replace(CFG, stage2_cuts=cuts)
    each = [stacked_maps([s], K, R, OMEGA, cfg) for s in systems]
    u_max = 0.55  # the least-squares l's peaks: 0.498, 0.604, 0.326, 0.424
    ref, _, _ = clipped_l(each[0], each, u_max)
    nominal_only, _, _ = clipped_l(each[0], each[:1], u_max)  # the least-squares l: its peak is 0.498
    assert ref != pytest.approx(nominal_only, rel=1e-3)  # another system binds: the nominal cones are not enough
    cones = ConeSet(systems, K, R, OMEGA, cfg)
    L, cost, status, programs = cones.feedforward(u_max)
    assert status == "optimal" and L[0, 0] == pytest.approx(ref, rel=SOLVER)
    assert cost == pytest.approx(cost_at(each[0], L[0, 0]), rel=1e-9)  # the nominal system's cost
    peaks = step_responses(systems, K, L, R, OMEGA, cfg)[1][:, 0]
    assert np.all(peaks <= u_max * (1 + 1e-6))
    if cuts:
        # the nominal cones admit the least-squares l, whose worst peak is the b = 0.8 loop's: it joins, and the
        # second program's l meets every cone
        first_peak = max(float(grid_peak(m, np.array([[nominal_only]]), 1)[0]) for m in each)
        assert [r["added"] for r in cones.rounds] == [[1], []] and programs == 2 and cones.active == [0, 1]
        assert [r["active"] for r in cones.rounds] == [1, 2] and {r["u_max"] for r in cones.rounds} == {u_max}
        assert cones.rounds[0]["worst_grid_peak"] == pytest.approx(first_peak, rel=SOLVER)
        assert cones.rounds[1]["worst_grid_peak"] == pytest.approx(u_max, rel=SOLVER)
    else:
        assert cones.active == [0, 1, 2, 3] and programs == 1 and cones.rounds == []
    # the tightening's second call keeps the active set and its maps
    again = cones.feedforward(0.95 * u_max)
    assert again[0][0, 0] == pytest.approx(clipped_l(each[0], each, 0.95 * u_max)[0], rel=SOLVER)
    assert set(cones.maps) == set(cones.active)


def test_two_systems_are_both_active_from_the_start():
    cones = ConeSet([system(1.0), system(1.6)], K, R, OMEGA, CFG)
    assert cones.active == [0, 1]
    assert ConeSet([system(1.0), system(1.6), system(0.8)], K, R, OMEGA, CFG).active == [0]  # three: cuts
    L, _, _, programs = cones.feedforward(0.45)  # below the nominal least-squares peak 0.498
    each = [stacked_maps([s], K, R, OMEGA, CFG) for s in (system(1.0), system(1.6))]
    assert programs == 1 and L[0, 0] == pytest.approx(clipped_l(each[0], each, 0.45)[0], rel=SOLVER)


def test_the_configured_solver_is_the_one_called():
    """A solver cvxpy does not have: every cone program says so, none falls back to cvxpy's default."""
    cfg = replace(CFG, solver="NO_SUCH_SOLVER")
    L, cost, status, programs = ConeSet([system(1.0), system(1.6)], K, R, OMEGA, cfg).feedforward(0.45)
    assert (L, cost, programs) == (None, math.inf, 1) and status.startswith("solver_error: ")
    assert "NO_SUCH_SOLVER" in status and "\n" not in status
    sys = sampled(1.0)
    lmi = SampledStateFeedback(sys, R, cfg)
    assert cone_limited_gains(lmi, 20.0, [sys], R, OMEGA, cfg, 0.45) == (math.inf, None, None, "riccati", None)


def test_the_cutting_plane_report_names_vertices_not_systems():
    nominal = system(1.0)
    vertices = [system(1.0), system(0.8), system(1.6), system(1.2)]  # the first is the nominal model itself
    systems = [nominal, *vertices[1:]]
    cones = ConeSet(systems, K, R, OMEGA, CFG)
    cones.feedforward(0.55)
    lmi = StateFeedbackLMI(nominal, R, replace(CFG, stage1_cuts=True), vertices)  # built, not solved
    report = cutting_plane_report(lmi, cones, systems, vertices)
    added = [v for r in cones.rounds for v in r["added"]]
    assert report == {
        "vertices": 4,
        "stage1_rounds": 0,
        "stage1_vertices": [],
        "stage1_trace": [],
        "stage2_rounds": len(cones.rounds),
        "stage2_vertices": sorted(i for i in cones.active if i > 0),  # systems[i] is vertices[i] here
        "stage2_trace": [{**r, "added": r["added"]} for r in cones.rounds],
    }
    assert added and 0 not in report["stage2_vertices"]
    # the same systems listed in another order: the report maps them back to the vertices' indices
    shuffled = [nominal, vertices[3], vertices[1], vertices[2]]
    cones2 = ConeSet(shuffled, K, R, OMEGA, CFG)
    cones2.feedforward(0.55)
    order = {1: 3, 2: 1, 3: 2}
    report2 = cutting_plane_report(lmi, cones2, shuffled, vertices)
    assert report2["stage2_vertices"] == sorted(order[i] for i in cones2.active if i > 0)
    assert [r["added"] for r in report2["stage2_trace"]] == [[order[i] for i in r["added"]] for r in cones2.rounds]
    assert cutting_plane_report(lmi, cones, systems, []) is None


def test_cone_limited_gains_are_stage_1_then_the_clipped_feedforward():
    systems = [sampled(1.0), sampled(1.5)]
    lmi = SampledStateFeedback(systems[0], R, CFG)
    K1, X1, _ = lmi.solve(20.0)
    each = [stacked_maps([s], K1, R, OMEGA, CFG) for s in systems]
    u_max = 0.45  # the least-squares l's peaks: 0.499 and 0.317
    cost, Kc, X, status, L = cone_limited_gains(lmi, 20.0, systems, R, OMEGA, CFG, u_max)
    np.testing.assert_array_equal(Kc, K1)
    np.testing.assert_array_equal(X, X1)
    assert status == "riccati" and L[0, 0] == pytest.approx(clipped_l(each[0], each, u_max)[0], rel=SOLVER)
    assert cost == pytest.approx(cost_at(each[0], L[0, 0]), rel=1e-9)
    assert cone_limited_gains(lmi, 20.0, systems, R, OMEGA, CFG, 1e-4) == (math.inf, None, None, "riccati", None)
    failed = cone_limited_gains(lmi, math.nan, systems, R, OMEGA, CFG, 0.3)
    assert failed[0] == math.inf and failed[1:3] == (None, None) and failed[3].startswith("riccati_failed: ")
    assert failed[4] is None


def _ls_peak(sys, lmi, q: float, cfg: TrackingConfig = CFG) -> float:
    """The least-squares feedforward's grid peak at integral weight q."""
    K_q = lmi.solve(q)[0]
    maps = stacked_maps([sys], K_q, R, OMEGA, cfg)
    return float(grid_peak(maps, least_squares_L(maps, 1), 1)[0])


#: A weight range where the least-squares peak of the sampled loop rises with q (0.42 to 0.53).
RISING = replace(CFG, control_weight=3.0, decay_rate=0.0, integral_range=(1.0, 15.0))


@pytest.mark.parametrize("initial", [1.5, 5.0, 14.0])
def test_the_weight_search_finds_a_weight_whose_least_squares_peak_is_the_target(initial):
    sys = sampled(1.0)
    cfg = replace(RISING, initial_weight=initial)
    lmi = SampledStateFeedback(sys, R, cfg)
    q_grid = np.geomspace(*cfg.integral_range, 25)
    peaks = np.array([_ls_peak(sys, lmi, q, cfg) for q in q_grid])
    assert np.all(np.diff(peaks) > 0.0)
    target = float(np.interp(math.log(4.0), np.log(q_grid), peaks))  # reached near q = 4
    q, K_q, X, status, solves, tried = _authority_weight(lmi, [sys], R, OMEGA, cfg, target, "tracking")
    assert abs(_ls_peak(sys, lmi, q, cfg) - target) <= cfg.search_ftol * target
    assert 1.0 <= q <= 15.0 and status == "riccati" and solves == len(tried)
    np.testing.assert_array_equal(K_q, lmi.solve(q)[0])
    np.testing.assert_array_equal(X, lmi.solve(q)[1])
    for log_q, (_, _, _, peak) in tried.items():  # every evaluation is recorded with its own peak
        assert peak == pytest.approx(_ls_peak(sys, lmi, math.exp(log_q), cfg), rel=1e-12)
    # the bracket walks from the initial weight by a factor 3 towards the target (up from 1.5, down from 5, 14)
    step = math.log(3.0) if initial < 4.0 else -math.log(3.0)
    assert math.log(initial) in tried and math.log(initial) + step in tried
    # and the search stops at the first weight within search_ftol of the target: no other one was
    near = [x for x, v in tried.items() if abs(v[3] - target) <= cfg.search_ftol * target]
    assert near == [math.log(q)] and list(tried)[-1] == math.log(q)


def test_a_target_met_at_the_initial_weight_ends_the_search_there():
    sys = sampled(1.0)
    cfg = replace(RISING, initial_weight=4.0)
    lmi = SampledStateFeedback(sys, R, cfg)
    q, *_, solves, tried = _authority_weight(lmi, [sys], R, OMEGA, cfg, _ls_peak(sys, lmi, 4.0, cfg), "tracking")
    assert q == 4.0 and solves == 1 and list(tried) == [math.log(4.0)]


def test_the_weight_search_stops_at_the_range_and_takes_the_nearest_weight():
    sys = sampled(1.0)
    cfg = replace(RISING, integral_range=(1.0, 2.0), initial_weight=1.5)
    lmi = SampledStateFeedback(sys, R, cfg)
    top = _ls_peak(sys, lmi, 2.0, cfg)
    q, *_, tried = _authority_weight(lmi, [sys], R, OMEGA, cfg, 2.0 * top, "tracking")
    assert q == pytest.approx(2.0, rel=1e-15) and sorted(tried) == pytest.approx([math.log(1.5), math.log(2.0)])
    low = _ls_peak(sys, lmi, 1.0, cfg)
    q, *_, tried = _authority_weight(lmi, [sys], R, OMEGA, cfg, 0.5 * low, "tracking")
    assert q == pytest.approx(1.0, rel=1e-15) and sorted(tried) == pytest.approx([0.0, math.log(1.5)])


def test_the_weight_search_over_several_systems_takes_the_worst_peak():
    """Continuous loops (stage 1 a small SDP over both): the worst system's peak of the nominal least squares."""
    systems = [system(1.0), system(0.8)]  # the second loop's peaks are the higher ones
    # its least-squares peak rises from 0.515 at q = 1 to 0.61 at q = 10 here, the nominal one's below 0.5
    cfg = replace(CFG, control_weight=3.0, decay_rate=0.2, integral_range=(1.0, 10.0), initial_weight=2.0)
    cfg = replace(cfg, search_ftol=0.002)
    lmi = StateFeedbackLMI(systems[0], R, cfg, systems)
    target = 0.58
    _, K_q, *_ = _authority_weight(lmi, systems, R, OMEGA, cfg, target, "robust")
    maps = stacked_maps(systems[:1], K_q, R, OMEGA, cfg)  # the nominal cost's least squares
    L = least_squares_L(maps, 1)
    peaks = [float(grid_peak(stacked_maps([s], K_q, R, OMEGA, cfg), L, 1)[0]) for s in systems]
    assert abs(peaks[1] - target) <= 0.002 * target and peaks[0] < peaks[1] * (1 - 0.01)


def test_the_per_channel_search_follows_the_scalar_one():
    """``weight_search: per_channel`` starts from the scalar search's weight and adds its own solves."""
    sys = sampled(1.0)
    cfg = replace(RISING, initial_weight=1.5, weight_search="per_channel")
    lmi = SampledStateFeedback(sys, R, cfg)
    target = _ls_peak(sys, lmi, 4.0, cfg)
    q, K_q, X, status, solves, tried = _authority_weight(lmi, [sys], R, OMEGA, cfg, target, "tracking")
    scalar = _authority_weight(lmi, [sys], R, OMEGA, replace(cfg, weight_search="scalar"), target, "tracking")
    q_ref, K_ref, X_ref, status_ref, n = per_channel_weights(lmi, [sys], R, OMEGA, cfg, scalar[0], target)
    assert q.shape == (1,) and q[0] == q_ref[0] and status == status_ref == "riccati"
    np.testing.assert_array_equal(K_q, K_ref)
    np.testing.assert_array_equal(X, X_ref)
    assert list(tried) == list(scalar[5])  # the same scalar search first
    assert solves == len(tried) + n and n > 1
    # a target no feedforward meets: every per-channel trial fails stage 2
    failed = _authority_weight(lmi, [sys], R, OMEGA, cfg, 1e-4, "tracking")
    assert not failed.ok and failed.design == "tracking"
    assert failed.reason == "tracking design: stage 2 failed at every integral weight of the per-channel search"


def test_a_weight_search_whose_stage_1_always_fails_names_the_first_weight():
    sys = replace(sampled(1.0, a=0.5), B2=np.zeros((2, 1)))  # unstable and no input: no Riccati solution
    lmi = SampledStateFeedback(sys, R, CFG)
    res = _authority_weight(lmi, [sys], R, OMEGA, CFG, 0.4, "tracking")
    status = lmi.solve(50.0)[2]
    assert status.startswith("riccati_failed: ")
    assert not res.ok and res.reason == f"tracking design: the state-feedback LMI failed at q=50 ({status})"
    assert res.design == "tracking"
