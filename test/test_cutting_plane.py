"""The robust design's cutting planes: active vertex sets in stage 1, stage 2 and the common-Lyapunov check.

Each vectorised vertex check is refereed by a per-vertex loop of the plain formula or of the per-system
functions; each cutting plane by the all-vertex program it relaxes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import cholesky

from heli_lmi_ros.certify.continuous import closed_loop, step_set_worst_case
from heli_lmi_ros.certify.vertices import CUTS_PER_ROUND, common_lyapunov, vertex_rates
from heli_lmi_ros.core.linalg import sym
from heli_lmi_ros.design.hinf import LMI_MARGIN
from heli_lmi_ros.design.robust_checks import vertex_systems
from heli_lmi_ros.design.tracking import (
    MIX_BLOCK,
    PREDICTOR_DUAL_SHARE,
    ConeSet,
    StateFeedbackLMI,
    _predicted_step,
    feedforward,
    grid_peak,
    least_squares_L,
    lmi_eigs,
    mixed_basis,
    stacked_maps,
    step_responses,
    synthesize_tracking,
    vec,
    vertex_lmis,
)
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate

pytestmark = pytest.mark.slow

#: Cyclic gains +-40 %, rotor lag and moment derivatives +-20 %: 8 vertices, where the nominal stage-1 X fails.
SET8 = {
    "uncertainty_groups": ["cyclic:Alon,Alat,Blon,Blat", "rotor_lag:tau_f", "moment:Lu,Lv,Lb,Lw,Mu,Mv,Ma,Mw"],
    "uncertainty_bounds": [0.4, 0.2, 0.2],
}


def referee_lmi_eig(sys, X, K, Bw, alpha):
    """Return lambda_max of He((A_a + alpha I) X + B2 K X) + Bw Bw^T, written out for one system."""
    M = (sys.A_a + alpha * np.eye(sys.A_a.shape[0])) @ X + sys.B2 @ K @ X
    return float(np.linalg.eigvalsh(M + M.T + Bw @ Bw.T).max())


@pytest.fixture(scope="module")
def set8():
    design = build_design(validate({**IDEAL_PARAMS, "design": "robust", **SET8}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    return design, gains, certs


def test_cutting_plane_gains_pass_every_vertex_check(set8):
    design, gains, certs = set8
    assert gains.ok, gains.reason
    vc = certs["vertex_certificates"]
    assert vc["vertex_count"] == 8 and vc["all_passed"]
    systems = vertex_systems(design.system, design.vertices)
    # every vertex re-checked here one by one: Hurwitz with the decay rate, step set within the margin
    for s in systems:
        cl = closed_loop(s, gains.K, gains.L)
        assert np.linalg.eigvals(cl.A).real.max() <= -design.tracking.decay_rate * (1 - 1e-6)
        bound = step_set_worst_case(s, gains.K, gains.L, design.R, design.omega).bound
        assert bound.max() <= gains.authority_margin
    # the stage-1 X meets every vertex's LMI, active or not (the decay-rate proof on the hull)
    X = gains.report["stage1_X"]
    Bw = design.system.B1 @ np.linalg.inv(cholesky(design.R, lower=False))
    eigs = [referee_lmi_eig(s, X, gains.K, Bw, design.tracking.decay_rate) for s in systems]
    assert max(eigs) < -LMI_MARGIN / 2
    # stage 2's L keeps every vertex's grid command within the program's u_max (per-system maps)
    u_max = gains.report["grid_u_max"]
    for s in systems:
        maps = stacked_maps([s], gains.K, design.R, design.omega, design.tracking)
        assert grid_peak(maps, gains.L, design.system.m).max() <= u_max * (1 + 1e-6)
    cp = gains.report["cutting_plane"]  # by default stage 1 takes every vertex, stage 2 the binding ones
    assert cp["vertices"] == 8 and cp["stage1_rounds"] == 0 and cp["stage1_vertices"] == list(range(8))
    assert cp["stage2_rounds"] >= 1 and set(cp["stage2_vertices"]) <= set(range(8))


def test_a_round_adds_the_vertices_the_nominal_x_violates(set8):
    design = set8[0]
    systems = vertex_systems(design.system, design.vertices)
    cfg, q = replace(design.tracking, stage1_cuts=True), 50.0
    lmi = StateFeedbackLMI(design.system, design.R, cfg, systems)
    K, X, _ = lmi.solve(q)
    assert K is not None and len(lmi.rounds) > 1
    # round 0 is the nominal LMI alone: the same SDP without vertices, solved here on its own
    K0, X0, _ = StateFeedbackLMI(design.system, design.R, cfg).solve(q)
    Bw = design.system.B1 @ np.linalg.inv(cholesky(design.R, lower=False))
    eig0 = np.array([referee_lmi_eig(s, X0, K0, Bw, cfg.decay_rate) for s in systems])
    violated = [int(i) for i in np.argsort(-eig0) if eig0[i] > -LMI_MARGIN / 2][:CUTS_PER_ROUND]
    assert violated and lmi.rounds[0]["added"] == violated
    assert lmi.rounds[0]["worst_lmi_eig"] == pytest.approx(eig0.max(), rel=1e-4)
    # the rounds end when one adds nothing or every vertex is active; the LMIs then hold at every vertex
    assert lmi.rounds[-1]["added"] == [] or len(lmi.active) == len(systems)
    assert sorted(lmi.active) == sorted(i for r in lmi.rounds for i in r["added"])
    assert max(referee_lmi_eig(s, X, K, Bw, cfg.decay_rate) for s in systems) < -LMI_MARGIN / 2


def test_stage2_round_adds_the_saturating_vertex_and_reaches_the_all_vertex_optimum(set8):
    design, g0, _ = set8  # the robust K, below its own authority: the nominal cones alone leave vertices above
    systems = [design.system, *vertex_systems(design.system, design.vertices)]
    cfg, m, u_max = design.tracking, design.system.m, 0.6
    cones = ConeSet(systems, g0.K, design.R, design.omega, cfg)
    L, cost, _, programs = cones.feedforward(u_max)
    assert L is not None and len(cones.rounds) > 1 and programs == len(cones.rounds)
    own = [stacked_maps([s], g0.K, design.R, design.omega, cfg) for s in systems]
    L0, _, _ = feedforward(own[0], m, u_max)  # round 0: the nominal model's cones only
    peak0 = np.array([grid_peak(maps, L0, m).max() for maps in own])
    violated = [int(i) for i in np.argsort(-peak0) if peak0[i] > u_max * (1 + 1e-7)][:CUTS_PER_ROUND]
    assert violated and cones.rounds[0]["added"] == violated
    # the relaxation's optimum is feasible for every system, so it is the all-system program's optimum
    assert max(grid_peak(maps, L, m).max() for maps in own) <= u_max * (1 + 1e-6)
    L_all, cost_all, _ = feedforward(stacked_maps(systems, g0.K, design.R, design.omega, cfg), m, u_max)
    assert cost == pytest.approx(cost_all, rel=1e-6)
    np.testing.assert_allclose(L, L_all, rtol=0, atol=1e-3 * np.abs(L_all).max())


def test_all_vertices_active_from_the_start_is_the_same_design(set8):
    design, gains, _ = set8
    systems = vertex_systems(design.system, design.vertices)
    cfg = design.tracking
    full = synthesize_tracking(
        design.system, design.R, design.omega, replace(cfg, stage1_cuts=False, stage2_cuts=False), systems
    )
    cut1 = synthesize_tracking(design.system, design.R, design.omega, replace(cfg, stage1_cuts=True), systems)
    assert full.ok and cut1.ok
    assert full.report["cutting_plane"]["stage2_rounds"] == 0 and cut1.report["cutting_plane"]["stage1_rounds"] > 1
    for cut in (gains, cut1):
        assert cut.report["integral_weight_q"] == pytest.approx(full.report["integral_weight_q"], rel=1e-9)
        assert cut.report["tracking_cost"] == pytest.approx(full.report["tracking_cost"], rel=1e-4)
        np.testing.assert_allclose(cut.K, full.K, rtol=0, atol=1e-4 * np.abs(full.K).max())
        np.testing.assert_allclose(cut.L, full.L, rtol=0, atol=1e-3 * np.abs(full.L).max())


def test_vectorised_vertex_checks_equal_the_per_system_ones(set8, tracking):
    design = set8[0]
    _, g0, _ = tracking
    systems = [design.system, *vertex_systems(design.system, design.vertices)]
    cfg, m = design.tracking, design.system.m
    cost, peak = step_responses(systems, g0.K, g0.L, design.R, design.omega, cfg)
    for k, s in enumerate(systems):
        maps = stacked_maps([s], g0.K, design.R, design.omega, cfg)
        assert cost[k] == pytest.approx(float(np.sum((maps["Ge"] @ vec(g0.L) + maps["he"]) ** 2)), rel=1e-9)
        np.testing.assert_allclose(peak[k], grid_peak(maps, g0.L, m), rtol=1e-9)
    X = g0.report["stage1_X"]
    Bw = design.system.B1 @ np.linalg.inv(cholesky(design.R, lower=False))
    A_a, B2 = np.array([s.A_a for s in systems]), np.array([s.B2 for s in systems])
    eigs = lmi_eigs(A_a, B2, X, g0.K, Bw, cfg)
    ref = [referee_lmi_eig(s, X, g0.K, Bw, cfg.decay_rate) for s in systems]
    np.testing.assert_allclose(eigs, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    A_cl = A_a + B2 @ g0.K
    P = np.linalg.inv(X)
    rates = vertex_rates(P, A_cl)
    Li = np.linalg.inv(np.linalg.cholesky(P))
    ref_rates = [-np.linalg.eigvalsh(Li @ (A.T @ P + P @ A) @ Li.T).max() / 2 for A in A_cl]
    np.testing.assert_allclose(rates, ref_rates, rtol=1e-9)


def test_common_lyapunov_cutting_plane_reaches_the_all_vertex_verdict(set8):
    design, gains, _ = set8
    systems = vertex_systems(design.system, design.vertices)
    A_cl = [closed_loop(s, gains.K, gains.L).A for s in systems]
    iterations = 3
    cut = common_lyapunov(A_cl, iterations=iterations)
    full = common_lyapunov(A_cl, iterations=iterations, cutting_plane=False)
    assert cut["holds"] and full["holds"]
    assert full["rounds"] == 0 and full["sdp_solves"] == 1 + iterations
    # both bisect the same true optimum from their own first rate: each ends within (upper - lo) / 2^iterations
    upper = cut["decay_rate_upper"]
    assert upper == full["decay_rate_upper"]
    lo = min(common_lyapunov(A_cl, iterations=0, cutting_plane=c)["decay_rate"] for c in (True, False))
    assert abs(cut["decay_rate"] - full["decay_rate"]) <= (upper - lo) / 2**iterations
    assert max(cut["decay_rate"], full["decay_rate"]) <= upper * (1 + 1e-9)
    # the re-checked rate holds at every vertex, active or not
    own = np.array([-np.linalg.eigvals(A).real.max() for A in A_cl])
    assert cut["decay_rate"] <= own.min() * (1 + 1e-9)
    # a candidate that holds replaces the first SDP
    cand = common_lyapunov(A_cl, iterations=0, candidate=np.linalg.inv(gains.report["stage1_X"]))
    assert cand["holds"] and cand["sdp_solves"] == 0 and cand["solver_status"] == "candidate re-checked"
    assert cand["decay_rate"] >= design.tracking.decay_rate * (1 - 1e-6)


def test_mixed_basis_is_an_orthonormal_basis_of_x_w_y():
    N, m = 7, 3
    Xb, Wb, Yb = mixed_basis(N, m)
    n = Xb.shape[0]
    np.testing.assert_array_equal(Xb, Xb.swapaxes(1, 2))
    np.testing.assert_array_equal(Yb, Yb.swapaxes(1, 2))
    iu, iy = np.triu_indices(N), np.triu_indices(m)
    # column k of the map z -> [svec X; vec W; svec Y] (upper triangles, unweighted)
    J = np.array([np.r_[Xb[k][iu], Wb[k].ravel(order="F"), Yb[k][iy]] for k in range(n)]).T
    assert J.shape == (n, n) == (iu[0].size + m * N + iy[0].size,) * 2
    np.testing.assert_allclose(J.T @ J, np.eye(n), rtol=0, atol=1e-14 * n)
    assert (np.count_nonzero(J, axis=0) <= MIX_BLOCK).all()


def plain_sdp(design, lmi, q):
    """Return the vertex SDP of ``lmi`` written out in cvxpy's own X, W, Y: one bmat expression a vertex."""
    import cvxpy as cp

    cfg, N, m = design.tracking, design.system.A_a.shape[0], design.system.m
    X, W, Y = cp.Variable((N, N), symmetric=True), cp.Variable((m, N)), cp.Variable((m, m), symmetric=True)
    eye = LMI_MARGIN * np.eye(N)
    cons = [X >> eye, sym(cp.bmat([[Y, W], [W.T, X]])) >> 0]
    cons += [sym(M) << -eye for s in lmi.vertices for M in vertex_lmis(s.A_a, s.B2, X, W, lmi.Bw, cfg, cp.bmat)]
    cost = cp.trace(lmi.Ct @ X @ lmi.Ct.T) + q**2 * cp.trace(lmi.Ci @ X @ lmi.Ci.T) + cp.trace(Y)
    assert cfg.control_weight == 1.0
    return cp.Problem(cp.Minimize(cost), cons), X, W


def fewest_entries_in_a_vertex_lmi(problem, vertices):
    """Return the fewest entries (upper triangle) any variable held by the vertex LMIs has in one of them."""
    import cvxpy as cp

    data = problem.get_problem_data(cp.CLARABEL, canon_backend="SCIPY")[0]
    ends = np.cumsum([k * (k + 1) // 2 for k in data["dims"].psd])
    assert ends.size == 2 + vertices  # X > 0, the H2 cost's block, then one LMI per vertex
    A = data["A"].tocsc()
    counts = np.array([np.diff(A[a:b].tocsc().indptr) for a, b in itertools.pairwise(ends[1:])])
    return counts[:, counts.max(axis=0) > 0].min()


def test_the_mixed_variables_appear_several_times_in_every_vertex_lmi(set8):
    design = set8[0]
    lmi = StateFeedbackLMI(design.system, design.R, design.tracking, vertex_systems(design.system, design.vertices))
    lmi.q2.value = np.ones(lmi.q2.shape)
    # in X, W some entries appear once in each vertex LMI (the pathology of mixed_basis's docstring)
    assert fewest_entries_in_a_vertex_lmi(plain_sdp(design, lmi, 1.0)[0], len(design.vertices)) == 1
    assert fewest_entries_in_a_vertex_lmi(lmi.problem, len(design.vertices)) >= MIX_BLOCK // 2


def test_the_vertex_sdp_in_matrix_form_is_the_sdp_in_x_w_y(set8):
    design, gains, _ = set8
    q = gains.report["integral_weight_q"]
    lmi = StateFeedbackLMI(design.system, design.R, design.tracking, vertex_systems(design.system, design.vertices))
    K, X, status = lmi.solve(q)
    ref, Xr, Wr = plain_sdp(design, lmi, q)
    ref.solve(solver="CLARABEL", **{k: v for k, v in lmi.solve_options.items() if k != "canon_backend"})
    assert status == ref.status == "optimal"
    # Clarabel's relative gap tolerance (VERTEX_CLARABEL) is 1e-7; (X, W) are determined less sharply than the cost
    assert lmi.problem.value == pytest.approx(ref.value, rel=1e-6)
    np.testing.assert_allclose(X, Xr.value, rtol=0, atol=1e-4 * np.abs(Xr.value).max())
    K0 = Wr.value @ np.linalg.inv(Xr.value)
    np.testing.assert_allclose(K, K0, rtol=0, atol=1e-4 * np.abs(K0).max())


def test_binding_vertices_are_the_fewest_that_carry_the_dual_share(set8):
    design = set8[0]
    systems = vertex_systems(design.system, design.vertices)
    lmi = StateFeedbackLMI(design.system, design.R, design.tracking, systems)
    assert lmi.binding_vertices() == []  # no solve yet: no duals
    assert lmi.solve(50.0)[0] is not None
    # every vertex active: one batched decay LMI, a cone per vertex in vertex order, after X > 0 and the cost's block
    (duals,) = [c.dual_value for c in lmi.problem.constraints[2:]]
    assert duals.shape == (len(systems), *design.system.A_a.shape)
    mass = np.array([np.linalg.norm(d) for d in duals])
    for share in (0.5, PREDICTOR_DUAL_SHARE, 0.999):
        got = lmi.binding_vertices(share)
        # brute force over every subset: the fewest vertices with that share of the mass, the heaviest of them
        need = min(
            (
                c
                for n in range(1, 9)
                for c in itertools.combinations(range(8), n)
                if mass[list(c)].sum() >= share * mass.sum()
            ),
            key=lambda c: (len(c), -mass[list(c)].sum()),
        )
        assert sorted(got) == sorted(need) and list(mass[got]) == sorted(mass[got], reverse=True)


def test_one_plant_keeps_the_plain_variables_and_clarabel_defaults(set8):
    import cvxpy as cp

    design = set8[0]
    systems = vertex_systems(design.system, design.vertices)
    for lmi in (
        StateFeedbackLMI(design.system, design.R, design.tracking),  # the nominal design: its gains bit for bit
        StateFeedbackLMI(design.system, design.R, replace(design.tracking, stage1_cuts=True), systems),  # round 0
    ):
        assert isinstance(lmi.X, cp.Variable) and lmi.X.shape == design.system.A_a.shape
        assert not set(lmi.solve_options) & {"max_step_fraction", "tol_feas", "canon_backend"}
    lmi = StateFeedbackLMI(design.system, design.R, design.tracking, systems)
    assert not isinstance(lmi.X, cp.Variable) and lmi.solve_options["canon_backend"] == "SCIPY"


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")  # Clarabel's defaults end inaccurate: the point
def test_the_vertex_sdp_is_solved_with_its_settings_and_only_an_optimal_point_counts(set8, monkeypatch):
    import cvxpy as cp

    design = set8[0]
    systems = vertex_systems(design.system, design.vertices)

    def fresh() -> StateFeedbackLMI:  # cvxpy keeps a problem's Clarabel instance, settings and all, for re-solves
        lmi = StateFeedbackLMI(design.system, design.R, design.tracking, systems)
        lmi.q2.value = np.full(lmi.q2.shape, 2500.0)
        return lmi

    lmi = fresh()
    _, X, _ = lmi.solve(50.0)
    assert X is not None and lmi.solve_options["max_step_fraction"] == 0.95
    # the settings reach Clarabel: one thread, deterministic, so the same settings give the same point to the bit
    same, default = fresh(), fresh()
    same.problem.solve(solver="CLARABEL", **same.solve_options)
    assert np.array_equal(X, (same.X.value + same.X.value.T) / 2.0)
    default.problem.solve(solver="CLARABEL", canon_backend="SCIPY")  # Clarabel's defaults: another point
    assert not np.array_equal(X, (default.X.value + default.X.value.T) / 2.0)

    def not_optimal(**_):  # the variables keep the last point, the solver calls it infeasible
        lmi.problem._status = cp.INFEASIBLE_INACCURATE

    monkeypatch.setattr(lmi.problem, "solve", not_optimal)
    assert lmi.solve(50.0) == (None, None, cp.INFEASIBLE_INACCURATE)

    def fails(**_):
        raise cp.error.SolverError("Clarabel failed.\nsecond line")

    monkeypatch.setattr(lmi.problem, "solve", fails)
    assert lmi.solve(50.0) == (None, None, "solver_error: Clarabel failed.")


def test_binding_vertices_of_a_cutting_plane_count_the_active_vertices_only(set8):
    design = set8[0]
    systems = vertex_systems(design.system, design.vertices)
    lmi = StateFeedbackLMI(design.system, design.R, replace(design.tracking, stage1_cuts=True), systems)
    assert lmi._solve_once(50.0)[0] is not None  # round 0: the nominal LMI alone, one plant, no vertex
    assert lmi.binding_vertices() == []
    lmi.active = [6, 1, 4]  # a round's active set, out of vertex order
    lmi._build()
    assert lmi._solve_once(50.0)[0] is not None
    # the batched LMI's cones: the nominal model's first, then the active vertices in the order they joined
    (duals,) = [c.dual_value for c in lmi.problem.constraints[2:]]
    assert duals.shape[0] == 1 + len(lmi.active)
    mass = np.zeros(len(systems))
    for v, d in zip(lmi.active, duals[1:], strict=True):
        mass[v] = np.linalg.norm(d)
    assert np.linalg.norm(duals[0]) > 0.0  # the nominal model's mass, which no vertex may receive
    got = lmi.binding_vertices(0.999)
    order = sorted(lmi.active, key=lambda v: -mass[v])
    need = order[: int(np.searchsorted(np.cumsum(mass[order]), 0.999 * mass.sum())) + 1]
    assert got == need


def test_the_predicted_step_is_the_log_log_secant_through_the_smaller_sdp(set8, monkeypatch):
    design = set8[0]
    sys, R, omega, cfg = design.system, design.R, design.omega, design.tracking
    systems = vertex_systems(sys, design.vertices)

    def peak_at(K):  # the search's peak: the nominal least-squares L, every system's grid peak
        L = least_squares_L(stacked_maps([sys], K, R, omega, cfg), sys.m)
        return float(step_responses([sys, *systems], K, L, R, omega, cfg)[1].max())

    lmi = StateFeedbackLMI(sys, R, cfg, systems)
    x0, step, target = math.log(50.0), -math.log(3.0), 0.7
    peak0 = peak_at(lmi.solve(50.0)[0])
    heavy = lmi.binding_vertices(0.5)
    assert 0 < len(heavy) <= len(systems) // 2
    monkeypatch.setattr(StateFeedbackLMI, "binding_vertices", lambda self: heavy)
    report = {}
    jump = _predicted_step(lmi, peak_at, x0, peak0, target, step, report)
    # the referee: the SDP over those vertices at q0 / 3, and the straight line through both points in log-log
    peak1 = peak_at(StateFeedbackLMI(sys, R, cfg, [systems[i] for i in heavy]).solve(50.0 / 3.0)[0])
    slope = math.log(peak1 / peak0) / step
    assert slope > 0.0 and report["vertices"] == len(heavy) and report["q"] == pytest.approx(50.0 / 3.0)
    assert report["peak"] == pytest.approx(peak1, rel=1e-9) and jump == pytest.approx(math.log(target / peak0) / slope)
    assert report["predicted_q"] == pytest.approx(50.0 * math.exp(jump))
    # a peak that does not rise with q predicts nothing (the plain step is taken)
    assert _predicted_step(lmi, lambda K: 2.0 * peak0, x0, peak0, target, step, {}) is None
    # nor does a binding set of more than half of the vertices
    monkeypatch.setattr(StateFeedbackLMI, "binding_vertices", lambda self: list(range(len(systems) // 2 + 1)))
    assert _predicted_step(lmi, peak_at, x0, peak0, target, step, {}) is None
